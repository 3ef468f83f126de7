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
//! [`ConvBackend::Avx512`] runs them in register-blocked AVX-512F tiles (x86_64 CPUs with
//! AVX-512F); [`ConvBackend::Auto`], the default, takes the fastest the CPU supports,
//! detected at run time.
//!
//! # Modules
//!
//! `layer` holds the [`Conv3d`] type and its tape node; `geom` the shapes, the padding and
//! the tap offsets, and the shift-GEMM problems; `backend` the choice of kernels; `portable`
//! and `avx512` the kernels.

#[cfg(target_arch = "x86_64")]
mod avx512;
mod backend;
mod geom;
mod layer;
mod portable;

pub use backend::ConvBackend;
pub use geom::Padding;
pub use layer::Conv3d;
