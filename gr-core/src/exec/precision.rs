//! The options of the GPU executor, [`Precision`] and [`GpuOptions`]: plain data that both
//! the device switch ([`Device`](crate::Device)) and the executor (`gr_core::gpu`) read, in
//! every build (with or without the `gpu` feature).

use std::fmt;

/// Floating-point precision of the GPU shaders.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Precision {
    /// 64-bit (needs an adapter with `SHADER_F64`); agrees with the CPU to a few ulps.
    #[default]
    F64,
    /// 32-bit: faster on most GPUs, but the constraints cancel heavily, so their values carry
    /// only a few significant digits (see the `gpu` tests for the errors measured).
    F32,
}

impl Precision {
    /// `"f64"` or `"f32"`.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }

    /// Bytes per value.
    #[must_use]
    pub const fn bytes(self) -> usize {
        match self {
            Precision::F64 => 8,
            Precision::F32 => 4,
        }
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// How the GPU executor runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct GpuOptions {
    /// Precision of the shaders (default `f64`).
    pub precision: Precision,
}
