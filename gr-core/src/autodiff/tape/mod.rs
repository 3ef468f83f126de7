//! A reverse-mode automatic-differentiation tape over arrays of `f64`.
//!
//! A [`Tape`] records one node per *fused* operation on whole arrays: an elementwise sum, a
//! square, a mean, or a complete generated constraint kernel ([`Tape::constraint`], whose
//! forward is [`cpu::forward`](crate::cpu::forward) and whose backward is the generated adjoint [`cpu::adjoint`](crate::cpu::adjoint)).
//! Operations are methods of the tape and return [`Var`] handles; [`Tape::backward`] walks
//! the nodes in reverse and returns the [`Gradients`] of the inputs that asked for one.
//!
//! ```
//! use gr_core::tape::Tape;
//! use ndarray::arr1;
//!
//! let mut tape = Tape::new();
//! let x = tape.input(arr1(&[1.0, -2.0, 3.0]), true)?;
//! let y = tape.square(x)?;
//! let loss = tape.mean(y)?;
//! let grads = tape.backward(loss)?;
//! assert_eq!(tape.scalar(loss)?, 14.0 / 3.0);
//! // d/dx mean(x²) = 2x / n
//! let g = grads.get(x).unwrap();
//! assert_eq!(g.as_slice().unwrap(), &[2.0 / 3.0, -4.0 / 3.0, 2.0]);
//! # Ok::<(), gr_core::GrError>(())
//! ```
//!
//! # Variables with names: boxes
//!
//! A value of shape (box, variable, x, y, z) with cubic boxes can carry the names of its
//! variable axis ([`Tape::input_boxes`], [`Tape::named`]); it is stored as a [`Boxes`], so a
//! kernel node finds its inputs by name and runs on it without a copy. Names propagate through
//! the operations that keep the value boxes-shaped: elementwise operations (the left operand's
//! names, else the right one's; two different sets of names are an error), [`Tape::interior`],
//! and [`Tape::slice_axis`] (along the variable axis the names are sliced too). A kernel's
//! result carries the names of the kernel's outputs (e.g. `Ham, Mom1, Mom2, Mom3`). Every other
//! result has no names.
//!
//! # The no-grad fast path
//!
//! An operation none of whose operands requires a gradient stores only its value: no
//! backward state, no parent list, and [`Tape::backward`] allocates no gradient buffer for it.
//! A tape built from constants only is a plain forward evaluation (see [`Tape::stats`]).
//!
//! # Memory: what each node keeps
//!
//! Every node keeps its **value** for the lifetime of the tape (it is what [`Tape::value`]
//! returns, and the backward of the operations that read it needs it). A node that requires a
//! gradient keeps, in addition, the indices of its operands and a small backward state:
//!
//! | operation | backward state | backward reads |
//! | --- | --- | --- |
//! | [`input`](Tape::input), [`input_boxes`](Tape::input_boxes), [`constant`](Tape::constant) | none | — |
//! | [`add`](Tape::add), [`sub`](Tape::sub), [`named`](Tape::named) | none | — |
//! | [`mul`](Tape::mul) | none | both operands' values |
//! | [`scale`](Tape::scale) | the factor | — |
//! | [`mask_mul`](Tape::mask_mul) | the mask (shared, `Arc`) | — |
//! | [`square`](Tape::square), [`abs`](Tape::abs) | none | the operand's value |
//! | [`sum`](Tape::sum), [`mean`](Tape::mean) | none (the shape is in the operand's [`Var`]) | — |
//! | [`interior`](Tape::interior), [`slice_axis`](Tape::slice_axis) | the offsets | — |
//! | [`stack`](Tape::stack) | none | — |
//! | [`constraint`](Tape::constraint) | `dx` and the kernel parameters | the input boxes |
//!
//! The constraint node stores no intermediate of the kernel: its backward recomputes the
//! field values and derivatives point by point and runs the generated adjoint
//! ([`cpu::adjoint`](crate::cpu::adjoint)), whose only temporary is one array of derivative cotangents per box in
//! flight. During [`Tape::backward`] a node's gradient buffer lives from the moment its first
//! consumer has been processed until the node itself has been; gradients of intermediate
//! results are then freed, and only those of inputs created with `requires_grad` are returned.

mod custom;
mod kernel;
mod ops;

pub use custom::CustomBackward;

use std::fmt;
use std::sync::atomic::{AtomicU64, Ordering};

use ndarray::{Array, ArrayD, ArrayViewD, Dimension, Ix5, IxDyn};

use crate::boxes::Boxes;
use crate::error::{GrError, Result};

/// The largest number of axes a tape value may have.
pub const MAX_NDIM: usize = 8;

/// Source of tape identities, so that a [`Var`] of one tape is rejected by another.
static NEXT_TAPE_ID: AtomicU64 = AtomicU64::new(1);

/// A handle to a value recorded on a [`Tape`]: the node index and the value's shape.
///
/// `Var` is `Copy`; it is only meaningful for the tape that created it (other tapes reject it
/// with [`GrError::Tape`]).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Var {
    tape: u64,
    index: usize,
    ndim: u8,
    dims: [usize; MAX_NDIM],
}

impl Var {
    /// The index of the node on its tape (nodes are numbered in the order of creation).
    #[must_use]
    pub fn index(&self) -> usize {
        self.index
    }

    /// The shape of the value.
    #[must_use]
    pub fn shape(&self) -> &[usize] {
        &self.dims[..usize::from(self.ndim)]
    }

    /// The number of elements of the value.
    #[must_use]
    pub fn len(&self) -> usize {
        self.shape().iter().product()
    }

    /// Whether the value has no elements.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl fmt::Debug for Var {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Var(#{} {:?})", self.index, self.shape())
    }
}

/// A node's value: a plain array, or boxes with named variables.
enum Value {
    Array(ArrayD<f64>),
    Boxes(Boxes),
}

impl Value {
    fn view(&self) -> ArrayViewD<'_, f64> {
        match self {
            Value::Array(a) => a.view(),
            Value::Boxes(b) => b.data.view().into_dyn(),
        }
    }

    fn names(&self) -> Option<&[String]> {
        match self {
            Value::Array(_) => None,
            Value::Boxes(b) => Some(&b.vars),
        }
    }

    /// Wraps `a`; with `names` as [`Boxes`] if `a` is boxes-shaped with one name per entry of
    /// axis 1, else as a plain array (the names are dropped).
    fn new(a: ArrayD<f64>, names: Option<Vec<String>>) -> Value {
        match names {
            Some(vars) if is_boxes_shape(a.shape(), vars.len()) => {
                // Cannot fail: the array has 5 axes and the boxes are cubic with one name per
                // variable (checked just above).
                let boxes = a
                    .into_dimensionality::<Ix5>()
                    .map_err(|e| GrError::Shape {
                        what: "tape value with variable names".into(),
                        expected: "(box, variable, x, y, z)".into(),
                        got: e.to_string(),
                    })
                    .and_then(|data| Boxes::new(data, vars));
                match boxes {
                    Ok(b) => Value::Boxes(b),
                    Err(e) => unreachable!("boxes-shaped array rejected: {e}"),
                }
            }
            _ => Value::Array(a),
        }
    }
}

/// Whether `shape` is (box, variable, x, y, z) with cubic boxes and `n_names` variables.
fn is_boxes_shape(shape: &[usize], n_names: usize) -> bool {
    shape.len() == 5 && shape[1] == n_names && shape[2] == shape[3] && shape[3] == shape[4]
}

/// The backward of one operation: cotangents of its operands from the cotangent of its value.
trait Backward: Send + Sync {
    /// `grad` is the cotangent of the node's value; `inputs` the operands' values; `needs[i]`
    /// whether operand `i` requires a gradient (entries that do not may be `None`).
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>>;

    /// Bytes of array data this backward state holds.
    fn saved_bytes(&self) -> usize {
        0
    }
}

/// What a node that requires a gradient stores besides its value.
struct GradFn {
    parents: Vec<usize>,
    backward: Box<dyn Backward>,
}

struct Node {
    op: &'static str,
    value: Value,
    requires_grad: bool,
    grad_fn: Option<GradFn>,
}

/// What a tape holds (see [`Tape::stats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TapeStats {
    /// Nodes recorded.
    pub nodes: usize,
    /// Nodes that require a gradient (inputs created with `requires_grad` included).
    pub requires_grad: usize,
    /// Nodes that store a backward (operations with an operand that requires a gradient).
    pub backward_nodes: usize,
    /// Bytes of the values of all nodes.
    pub value_bytes: usize,
    /// Bytes of array data held by backward states (the masks of [`Tape::mask_mul`]).
    pub saved_bytes: usize,
}

/// A reverse-mode tape: owns every recorded value and the backward of every operation that
/// needs one. See the [module documentation](self) for the operations and their memory.
pub struct Tape {
    id: u64,
    nodes: Vec<Node>,
}

impl Default for Tape {
    fn default() -> Self {
        Self::new()
    }
}

impl fmt::Debug for Tape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut l = f.debug_list();
        for (i, n) in self.nodes.iter().enumerate() {
            l.entry(&format_args!(
                "#{i} {} {:?}{}",
                n.op,
                n.value.view().shape(),
                if n.requires_grad { " (grad)" } else { "" }
            ));
        }
        l.finish()
    }
}

fn tape_err(op: &str, why: impl Into<String>) -> GrError {
    GrError::Tape {
        op: op.into(),
        why: why.into(),
    }
}

fn shape_err(what: String, expected: &[usize], got: &[usize]) -> GrError {
    GrError::Shape {
        what,
        expected: format!("{expected:?}"),
        got: format!("{got:?}"),
    }
}

impl Tape {
    /// An empty tape.
    #[must_use]
    pub fn new() -> Self {
        Tape {
            id: NEXT_TAPE_ID.fetch_add(1, Ordering::Relaxed),
            nodes: Vec::new(),
        }
    }

    /// Number of recorded nodes.
    #[must_use]
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// Whether nothing has been recorded.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// Counts of what the tape holds: nodes, backward states and bytes.
    #[must_use]
    pub fn stats(&self) -> TapeStats {
        let mut s = TapeStats {
            nodes: self.nodes.len(),
            ..TapeStats::default()
        };
        for n in &self.nodes {
            s.requires_grad += usize::from(n.requires_grad);
            s.value_bytes += n.value.view().len() * std::mem::size_of::<f64>();
            if let Some(f) = &n.grad_fn {
                s.backward_nodes += 1;
                s.saved_bytes += f.backward.saved_bytes();
            }
        }
        s
    }

    /// Checks that `v` belongs to this tape.
    fn node(&self, v: Var, op: &str) -> Result<&Node> {
        if v.tape != self.id {
            return Err(tape_err(op, format!("{v:?} belongs to another tape")));
        }
        self.nodes
            .get(v.index)
            .ok_or_else(|| tape_err(op, format!("{v:?} is not on this tape")))
    }

    /// The value of `v`.
    ///
    /// # Errors
    /// [`GrError::Tape`] if `v` belongs to another tape.
    pub fn value(&self, v: Var) -> Result<ArrayViewD<'_, f64>> {
        Ok(self.node(v, "value")?.value.view())
    }

    /// The value of a variable with exactly one element (a loss), as a number.
    ///
    /// # Errors
    /// [`GrError::Tape`] if `v` belongs to another tape or does not have one element.
    pub fn scalar(&self, v: Var) -> Result<f64> {
        let value = self.node(v, "scalar")?.value.view();
        match value.iter().next() {
            Some(&x) if value.len() == 1 => Ok(x),
            _ => Err(tape_err(
                "scalar",
                format!("{v:?} has {} elements, not 1", value.len()),
            )),
        }
    }

    /// The variable names of `v` (the labels of axis 1 of a boxes-shaped value), if it has
    /// any.
    ///
    /// # Errors
    /// [`GrError::Tape`] if `v` belongs to another tape.
    pub fn names(&self, v: Var) -> Result<Option<&[String]>> {
        Ok(self.node(v, "names")?.value.names())
    }

    /// Whether a gradient flows to `v` (it is an input created with `requires_grad`, or it
    /// depends on one).
    ///
    /// # Errors
    /// [`GrError::Tape`] if `v` belongs to another tape.
    pub fn requires_grad(&self, v: Var) -> Result<bool> {
        Ok(self.node(v, "requires_grad")?.requires_grad)
    }

    /// Whether the node of `v` stores a backward (false on the no-grad fast path and for
    /// inputs).
    ///
    /// # Errors
    /// [`GrError::Tape`] if `v` belongs to another tape.
    pub fn has_backward(&self, v: Var) -> Result<bool> {
        Ok(self.node(v, "has_backward")?.grad_fn.is_some())
    }

    fn var_of(&self, index: usize, shape: &[usize]) -> Var {
        let mut dims = [0; MAX_NDIM];
        dims[..shape.len()].copy_from_slice(shape);
        Var {
            tape: self.id,
            index,
            // Every value has at most MAX_NDIM axes (checked where values enter the tape).
            ndim: shape.len() as u8,
            dims,
        }
    }

    fn check_ndim(op: &str, shape: &[usize]) -> Result<()> {
        if shape.len() > MAX_NDIM {
            Err(tape_err(
                op,
                format!(
                    "a value of shape {shape:?} has {} axes; the tape allows at most {MAX_NDIM}",
                    shape.len()
                ),
            ))
        } else {
            Ok(())
        }
    }

    /// Records a node. `backward` is only called (and its state only kept) if an operand
    /// requires a gradient.
    fn push<B: Backward + 'static>(
        &mut self,
        op: &'static str,
        value: Value,
        parents: &[Var],
        backward: impl FnOnce() -> B,
    ) -> Var {
        let requires_grad = parents.iter().any(|p| self.nodes[p.index].requires_grad);
        let grad_fn = requires_grad.then(|| GradFn {
            parents: parents.iter().map(|p| p.index).collect(),
            backward: Box::new(backward()),
        });
        let index = self.nodes.len();
        let v = self.var_of(index, value.view().shape());
        self.nodes.push(Node {
            op,
            value,
            requires_grad,
            grad_fn,
        });
        v
    }

    fn push_leaf(&mut self, op: &'static str, value: Value, requires_grad: bool) -> Result<Var> {
        Self::check_ndim(op, value.view().shape())?;
        let index = self.nodes.len();
        let v = self.var_of(index, value.view().shape());
        self.nodes.push(Node {
            op,
            value,
            requires_grad,
            grad_fn: None,
        });
        Ok(v)
    }

    /// Records an input array; with `requires_grad` its gradient is returned by
    /// [`Tape::backward`].
    ///
    /// # Errors
    /// [`GrError::Tape`] if the array has more than [`MAX_NDIM`] axes.
    pub fn input<D: Dimension>(
        &mut self,
        value: Array<f64, D>,
        requires_grad: bool,
    ) -> Result<Var> {
        self.push_leaf("input", Value::Array(value.into_dyn()), requires_grad)
    }

    /// Records a constant: an input that never gets a gradient.
    ///
    /// # Errors
    /// As [`Tape::input`].
    pub fn constant<D: Dimension>(&mut self, value: Array<f64, D>) -> Result<Var> {
        self.push_leaf("constant", Value::Array(value.into_dyn()), false)
    }

    /// Records boxes of grid data (axes (box, variable, x, y, z)) with their variable names,
    /// for kernels ([`Tape::constraint`]) to read by name. The gradient has the shape of
    /// `boxes.data`.
    ///
    /// # Errors
    /// [`GrError::Shape`] if the boxes are not cubic or the names do not match the variable
    /// axis.
    pub fn input_boxes(&mut self, boxes: Boxes, requires_grad: bool) -> Result<Var> {
        // Re-validate: the fields of `Boxes` are public.
        let boxes = Boxes::new(boxes.data, boxes.vars)?;
        self.push_leaf("input_boxes", Value::Boxes(boxes), requires_grad)
    }

    /// Reverse mode from a scalar `loss` (one element; seed 1): the gradients of `loss` with
    /// respect to every input created with `requires_grad` that it depends on.
    ///
    /// # Errors
    /// [`GrError::Tape`] if `loss` belongs to another tape, has more than one element, or does
    /// not depend on any input that requires a gradient; errors of a kernel's adjoint.
    pub fn backward(&self, loss: Var) -> Result<Gradients> {
        self.node(loss, "backward")?;
        if loss.len() != 1 {
            return Err(tape_err(
                "backward",
                format!(
                    "the loss must have one element, {loss:?} has {}; use backward_with and a \
                     cotangent for other values",
                    loss.len()
                ),
            ));
        }
        self.backward_with(loss, ArrayD::ones(IxDyn(loss.shape())))
    }

    /// Reverse mode from any variable `out` with the cotangent `seed` (of the shape of
    /// `out`): the gradients of `Σ seed · out` (a vector–Jacobian product).
    ///
    /// # Errors
    /// [`GrError::Shape`] if `seed` does not have the shape of `out`; otherwise as
    /// [`Tape::backward`].
    pub fn backward_with(&self, out: Var, seed: ArrayD<f64>) -> Result<Gradients> {
        let op = "backward";
        let root = self.node(out, op)?;
        if seed.shape() != out.shape() {
            return Err(shape_err(
                format!("tape backward: the cotangent of {out:?}"),
                out.shape(),
                seed.shape(),
            ));
        }
        if !root.requires_grad {
            return Err(tape_err(
                op,
                format!("{out:?} does not depend on any input created with requires_grad"),
            ));
        }
        let mut pending: Vec<Option<ArrayD<f64>>> = Vec::new();
        pending.resize_with(out.index + 1, || None);
        pending[out.index] = Some(seed);
        let mut leaves = Vec::new();
        for i in (0..=out.index).rev() {
            let Some(grad) = pending[i].take() else {
                continue;
            };
            let node = &self.nodes[i];
            let Some(f) = &node.grad_fn else {
                // An input created with requires_grad.
                leaves.push((i, grad));
                continue;
            };
            let inputs: Vec<&Value> = f.parents.iter().map(|&p| &self.nodes[p].value).collect();
            let needs: Vec<bool> = f
                .parents
                .iter()
                .map(|&p| self.nodes[p].requires_grad)
                .collect();
            let grads = f.backward.backward(grad, &inputs, &needs)?;
            for ((&p, g), &need) in f.parents.iter().zip(grads).zip(&needs) {
                let Some(g) = g.filter(|_| need) else {
                    continue;
                };
                let expected = self.nodes[p].value.view();
                if g.shape() != expected.shape() {
                    return Err(shape_err(
                        format!("tape backward of {} (#{i}): gradient of #{p}", node.op),
                        expected.shape(),
                        g.shape(),
                    ));
                }
                pending[p] = Some(match pending[p].take() {
                    None => g,
                    Some(mut acc) => {
                        acc += &g;
                        acc
                    }
                });
            }
        }
        leaves.reverse();
        Ok(Gradients {
            tape: self.id,
            grads: leaves,
        })
    }
}

/// The gradients returned by [`Tape::backward`]: one array per input created with
/// `requires_grad` that the loss depends on, of the shape of that input.
#[derive(Clone, Debug)]
pub struct Gradients {
    tape: u64,
    /// (node index, gradient), by increasing node index.
    grads: Vec<(usize, ArrayD<f64>)>,
}

impl Gradients {
    fn position(&self, v: Var) -> Option<usize> {
        if v.tape != self.tape {
            return None;
        }
        self.grads.binary_search_by_key(&v.index, |g| g.0).ok()
    }

    /// The gradient with respect to `v`: `None` if `v` is not an input created with
    /// `requires_grad`, the loss does not depend on it, or `v` belongs to another tape.
    #[must_use]
    pub fn get(&self, v: Var) -> Option<&ArrayD<f64>> {
        self.position(v).map(|k| &self.grads[k].1)
    }

    /// Moves the gradient with respect to `v` out (as [`Gradients::get`], without a copy).
    pub fn remove(&mut self, v: Var) -> Option<ArrayD<f64>> {
        self.position(v).map(|k| self.grads.remove(k).1)
    }

    /// Number of gradients held.
    #[must_use]
    pub fn len(&self) -> usize {
        self.grads.len()
    }

    /// Whether no gradient is held.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.grads.is_empty()
    }
}
