//! Which SIMD instructions the CPU executor runs on, chosen at run time.
//!
//! One build carries every path of its architecture: AVX-512F, AVX2 + FMA and portable on
//! x86_64, portable elsewhere. [`Simd::current`] picks the fastest the CPU has, once per call
//! of an executor, unless the environment variable `GR_SIMD` (`avx512`, `avx2` or
//! `portable`) or [`with_path`] forces one. The paths compute the same IEEE operations, so
//! the kernels' outputs are bit-identical on all of them and their gradients equal (a zero
//! where no stencil tap reaches may have the other sign; see [`lanes`](super::lanes)); only
//! sums over the lanes of a row (the sums of squares of the loss) are added in another order.
//!
//! ```
//! use gr_core::{Simd, SimdPath};
//! let simd = Simd::current()?; // GR_SIMD, or the fastest path of this CPU
//! println!("kernels run on {}", simd.path());
//! let portable = gr_core::simd::with_path(SimdPath::Portable, || Simd::current())??;
//! assert_eq!(portable.path(), SimdPath::Portable);
//! # Ok::<(), gr_core::GrError>(())
//! ```

use std::cell::Cell;
use std::fmt;
use std::str::FromStr;
use std::sync::OnceLock;

use crate::error::{GrError, Result};
use crate::lanes::OnLanes;
#[cfg(target_arch = "x86_64")]
use crate::lanes::{Avx2Lanes, Avx512Lanes, Chunk, OnChunk};

/// The environment variable that forces a [`SimdPath`].
pub const SIMD_ENV: &str = "GR_SIMD";

/// An instruction set the CPU executor can run the kernels on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SimdPath {
    /// AVX-512F: 8 lanes of `f64` (x86_64).
    Avx512,
    /// AVX2 and FMA: 4 lanes of `f64` (x86_64).
    Avx2,
    /// One point at a time in `f64`: every CPU.
    Portable,
}

impl SimdPath {
    /// Every path, fastest first.
    pub const ALL: [SimdPath; 3] = [SimdPath::Avx512, SimdPath::Avx2, SimdPath::Portable];

    /// The name `GR_SIMD` takes: `avx512`, `avx2` or `portable`.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            SimdPath::Avx512 => "avx512",
            SimdPath::Avx2 => "avx2",
            SimdPath::Portable => "portable",
        }
    }

    /// Grid points per vector.
    #[must_use]
    pub const fn lanes(self) -> usize {
        match self {
            SimdPath::Avx512 => 8,
            SimdPath::Avx2 => 4,
            SimdPath::Portable => 1,
        }
    }

    /// The instructions the path needs beyond the architecture's baseline: `AVX-512F`,
    /// `AVX2 and FMA`, or none.
    #[must_use]
    pub const fn instructions(self) -> &'static str {
        match self {
            SimdPath::Avx512 => "AVX-512F",
            SimdPath::Avx2 => "AVX2 and FMA",
            SimdPath::Portable => "none",
        }
    }

    /// Whether this CPU has the path's instructions (detected at run time).
    #[must_use]
    pub fn is_available(self) -> bool {
        match self {
            SimdPath::Portable => true,
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx2 => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx512 | SimdPath::Avx2 => false,
        }
    }

    /// The paths this CPU has, fastest first (`Portable` always among them).
    #[must_use]
    pub fn available() -> Vec<SimdPath> {
        SimdPath::ALL
            .into_iter()
            .filter(|p| p.is_available())
            .collect()
    }

    /// The fastest path this CPU has.
    #[must_use]
    pub fn best() -> SimdPath {
        SimdPath::ALL
            .into_iter()
            .find(|p| p.is_available())
            .unwrap_or(SimdPath::Portable)
    }

    /// The proof that this CPU has the path.
    ///
    /// # Errors
    /// [`GrError::Simd`] if it does not, naming the instructions it lacks.
    pub fn select(self) -> Result<Simd> {
        if self.is_available() {
            Ok(Simd(self))
        } else {
            Err(GrError::Simd {
                path: self.name().into(),
                problem: format!(
                    "this CPU lacks {} (it has: {})",
                    self.instructions(),
                    names(&SimdPath::available())
                ),
            })
        }
    }
}

/// `a, b, c`.
fn names(paths: &[SimdPath]) -> String {
    paths
        .iter()
        .map(|p| p.name())
        .collect::<Vec<_>>()
        .join(", ")
}

impl fmt::Display for SimdPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SimdPath {
    type Err = GrError;

    /// Parses a [`SimdPath::name`] (case-insensitive).
    fn from_str(s: &str) -> Result<Self> {
        SimdPath::ALL
            .into_iter()
            .find(|p| p.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| GrError::Simd {
                path: s.into(),
                problem: format!("not a SIMD path (one of: {})", names(&SimdPath::ALL)),
            })
    }
}

/// A [`SimdPath`] that this CPU has: made only by [`SimdPath::select`] (and
/// [`Simd::current`]), so running on it is sound.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Simd(SimdPath);

thread_local! {
    /// The path [`with_path`] forces on this thread.
    static FORCED: Cell<Option<Simd>> = const { Cell::new(None) };
}

impl Simd {
    /// The path the executors use now: the one [`with_path`] forces on this thread, else the
    /// one `GR_SIMD` names, else the fastest this CPU has.
    ///
    /// # Errors
    /// [`GrError::Simd`] if `GR_SIMD` names no path, or one this CPU lacks.
    pub fn current() -> Result<Simd> {
        if let Some(s) = FORCED.get() {
            return Ok(s);
        }
        static FROM_ENV: OnceLock<std::result::Result<Simd, (String, String)>> = OnceLock::new();
        FROM_ENV
            .get_or_init(|| {
                let chosen = match std::env::var(SIMD_ENV) {
                    Ok(v) if !v.trim().is_empty() => {
                        v.parse::<SimdPath>().and_then(SimdPath::select)
                    }
                    _ => SimdPath::best().select(),
                };
                chosen.map_err(|e| match e {
                    GrError::Simd { path, problem } => (path, problem),
                    other => (String::new(), other.to_string()),
                })
            })
            .clone()
            .map_err(|(path, problem)| GrError::Simd {
                path: format!("{SIMD_ENV}={path}"),
                problem,
            })
    }

    /// The path.
    #[must_use]
    pub fn path(self) -> SimdPath {
        self.0
    }

    /// Runs `f` on this path's lanes, in a function compiled with its instructions.
    pub fn run<F: OnLanes>(self, f: F) -> F::Output {
        /// `f` as code for the lanes `S`.
        #[cfg(target_arch = "x86_64")]
        struct On<F>(F);
        #[cfg(target_arch = "x86_64")]
        impl<F: OnLanes, S: Chunk> OnChunk<S> for On<F> {
            type Output = F::Output;
            #[inline(always)]
            fn run(self) -> F::Output {
                self.0.run::<S>()
            }
        }
        match self.0 {
            SimdPath::Portable => f.run::<f64>(),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx2 => Avx2Lanes::enter(On(f)),
            #[cfg(target_arch = "x86_64")]
            SimdPath::Avx512 => Avx512Lanes::enter(On(f)),
            #[cfg(not(target_arch = "x86_64"))]
            SimdPath::Avx2 | SimdPath::Avx512 => {
                unreachable!("a Simd of an x86_64 path exists only on x86_64")
            }
        }
    }
}

/// Runs `f` with the executors of this thread on `path` (the calls `f` makes; the tasks they
/// spread over rayon's threads run on the path of the call that made them).
///
/// # Errors
/// [`GrError::Simd`] if this CPU lacks the path.
pub fn with_path<R>(path: SimdPath, f: impl FnOnce() -> R) -> Result<R> {
    let simd = path.select()?;
    /// Puts the previous setting back, also when `f` panics.
    struct Restore(Option<Simd>);
    impl Drop for Restore {
        fn drop(&mut self) {
            FORCED.set(self.0);
        }
    }
    let _restore = Restore(FORCED.replace(Some(simd)));
    Ok(f())
}

/// The CPU's model name (Linux's `/proc/cpuinfo`), or the architecture where it is unknown:
/// for the machine line of benchmarks and reports.
#[must_use]
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .and_then(|v| v.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_owned())
}

/// One line naming the machine a measurement ran on: the CPU model, the SIMD path of
/// [`Simd::current`] (and the paths the CPU has) and the threads of rayon's pool.
///
/// # Errors
/// As [`Simd::current`].
pub fn machine_line() -> Result<String> {
    Ok(format!(
        "machine: {}; SIMD path {} (the CPU has: {}; {SIMD_ENV} forces one); {} threads",
        cpu_model(),
        Simd::current()?.path(),
        names(&SimdPath::available()),
        rayon::current_num_threads()
    ))
}
