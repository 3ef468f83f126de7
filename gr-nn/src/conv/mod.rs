//! 3-D convolution ([`Conv3d`]) as one tape node, computed by shift-GEMMs.
//!
//! Layouts are PyTorch's: the input is (batch, channel, x, y, z) (NCDHW with D = x, z
//! fastest), the weight (out, in, kx, ky, kz), the bias (out).
//!
//! # The shift-GEMM
//!
//! Each box is zero-padded to `(C, X+2p, Y+2p, Z+2p)` and seen as a matrix of `C` rows of
//! its flat padded points. With the strides of the padded box, output point `(x, y, z)` sits
//! at flat index `q = x·Sx + y·Sy + z` and kernel tap `(a, b, d)` at offset
//! `off = a·Sx + b·Sy + d`, so `out[o, q] = b[o] + Σ_taps Σ_c W[o, c, tap] · in[c, q + off]`:
//! one GEMM per tap over strided views of the weight and of the padded input (no im2col
//! copy). The flat range also covers points whose `y` or `z` lies past the output (they are
//! computed and dropped when the result is cropped). Work is split over (box, block of
//! x-planes) with rayon; each block keeps its output rows in cache across the `k³` GEMMs.
//!
//! The backward is the same computation twice over: the input gradient is a shift-GEMM of
//! the output gradient, zero-padded by `k-1` on the low side of each axis, with the
//! transposed and flipped taps; the weight gradient is `Σ_q gout[o, q] · in[c, q + off]`, one
//! GEMM per tap and block, summed over blocks.
//!
//! # Backends
//!
//! A [`ConvBackend`] picks the kernels per layer ([`Conv3d::with_backend`]):
//! [`ConvBackend::Portable`] runs the sums as `matrixmultiply` GEMMs on any CPU;
//! [`ConvBackend::Avx2`] and [`ConvBackend::Avx512`] run them in register-blocked tiles
//! (x86_64 CPUs with AVX2 and FMA, with AVX-512F); [`ConvBackend::Auto`], the default, takes
//! the backend the environment variable [`SIMD_ENV`] (`GR_SIMD`) names, or else the fastest
//! the CPU supports, detected at run time (AVX-512, then AVX2, then portable).
//!
//! # Modules
//!
//! `layer` holds the [`Conv3d`] type and its tape node; `geom` the shapes, the padding and
//! the tap offsets, and the shift-GEMM problems; `backend` the choice of kernels; `portable`
//! the portable kernels; `simd` the register-blocked tiles and their drivers, written once
//! over a vector type, and `avx2` and `avx512` the instruction sets they run on.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod backend;
#[cfg(all(test, target_arch = "x86_64"))]
mod emulated;
mod geom;
mod layer;
mod portable;
#[cfg(target_arch = "x86_64")]
mod simd;

pub use backend::{ConvBackend, SIMD_ENV};
pub use geom::Padding;
pub use layer::Conv3d;
