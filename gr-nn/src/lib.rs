//! `gr-nn`: neural-network layers on the `gr-core` tape, in `f64`.
//!
//! - [`Conv3d`] (PyTorch layouts and initialisation, shift-GEMM forward and backward as one
//!   tape node, on the kernels of a [`ConvBackend`]), [`Relu`] and [`Gelu`] (one node each);
//! - [`Module`] and [`Sequential`], with parameters held apart in [`Params`] under PyTorch
//!   `nn.Sequential` names;
//! - the optimisers [`Adam`] and [`Lbfgs`] with PyTorch's semantics, on flat vectors;
//! - [`safetensors`] checkpoints that PyTorch reads.
//!
//! ```
//! use gr_core::tape::Tape;
//! use gr_nn::{Conv3d, Gelu, Module, Padding, Sequential};
//! use ndarray::Array5;
//!
//! let net = Sequential::new()
//!     .push(Conv3d::new(2, 4, 3, Padding::Same, true)?)
//!     .push(Gelu)
//!     .push(Conv3d::new(4, 2, 3, Padding::Same, true)?);
//! let params = net.init_params(7);
//! assert_eq!(params.names().collect::<Vec<_>>(), ["0.weight", "0.bias", "2.weight", "2.bias"]);
//!
//! let mut tape = Tape::new();
//! let vars = params.record(&mut tape)?;
//! let x = tape.constant(Array5::<f64>::ones((1, 2, 5, 5, 5)))?;
//! let y = net.forward(&mut tape, x, &vars)?;
//! let y2 = tape.square(y)?;
//! let loss = tape.mean(y2)?;
//! let grads = tape.backward(loss)?;
//! let g = params.flat_gradient(&vars, &grads)?;
//! assert_eq!(g.len(), params.num_elements());
//! # Ok::<(), gr_nn::NnError>(())
//! ```

pub mod activation;
pub mod adam;
pub mod conv;
pub mod error;
pub mod lbfgs;
pub mod module;
pub mod optim_state;
pub mod params;
pub mod safetensors;
pub mod sequential;

pub use activation::{activate, Activation, Gelu, Relu};
pub use adam::{Adam, AdamConfig};
pub use conv::{Conv3d, ConvBackend, Padding};
pub use error::{NnError, Result};
pub use lbfgs::{Lbfgs, LbfgsConfig, LineSearch};
pub use module::{Module, ParamSpec};
pub use optim_state::StateTensors;
pub use params::Params;
pub use sequential::Sequential;
