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

use std::fmt;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use ndarray::{Array, ArrayD, ArrayViewD, Axis, Dimension, Ix5, IxDyn, Slice};

use crate::boxes::Boxes;
use crate::device::Device;
use crate::error::{GrError, Result};
use crate::kernel::PointKernel;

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

/// The backward of an operation defined outside this module (a layer of `gr-nn`, an
/// interpolation): recorded with [`Tape::custom`].
pub trait CustomBackward: Send + Sync {
    /// The cotangents of the operands from `grad`, the cotangent of the node's value.
    /// `inputs` are the operands' values, `needs[i]` whether operand `i` requires a gradient;
    /// return one entry per operand (`None` where it needs none), each of its operand's shape.
    ///
    /// # Errors
    /// Whatever the operation reports; it stops [`Tape::backward`].
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[ArrayViewD<'_, f64>],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>>;

    /// Bytes of array data this backward state holds (for [`Tape::stats`]).
    fn saved_bytes(&self) -> usize {
        0
    }
}

/// Adapter from a [`CustomBackward`] to the tape's own backward.
struct Custom<B>(B);

impl<B: CustomBackward> Backward for Custom<B> {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        let views: Vec<ArrayViewD<'_, f64>> = inputs.iter().map(|v| v.view()).collect();
        self.0.backward(grad, &views, needs)
    }

    fn saved_bytes(&self) -> usize {
        self.0.saved_bytes()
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

    /// `v` with the variable names `names` (a copy of the value; the gradient passes through
    /// unchanged).
    ///
    /// # Errors
    /// [`GrError::Shape`] if `v` is not (box, variable, x, y, z) with cubic boxes and one name
    /// per variable.
    pub fn named(&mut self, v: Var, names: &[&str]) -> Result<Var> {
        let node = self.node(v, "named")?;
        let shape = node.value.view().shape().to_vec();
        if !is_boxes_shape(&shape, names.len()) {
            return Err(GrError::Shape {
                what: format!("tape named: {v:?} with {} variable names", names.len()),
                expected: format!("(boxes, {}, N, N, N)", names.len()),
                got: format!("{shape:?}"),
            });
        }
        let value = Value::new(
            node.value.view().to_owned(),
            Some(names.iter().map(|s| s.to_string()).collect()),
        );
        Ok(self.push("named", value, &[v], || Identity))
    }

    /// The names a result of an elementwise operation on `a` and `b` carries.
    fn merged_names(&self, op: &str, a: Var, b: Var) -> Result<Option<Vec<String>>> {
        let (na, nb) = (
            self.nodes[a.index].value.names(),
            self.nodes[b.index].value.names(),
        );
        match (na, nb) {
            (Some(x), Some(y)) if x != y => Err(tape_err(
                op,
                format!(
                    "the operands have different variable names: [{}] and [{}]",
                    x.join(", "),
                    y.join(", ")
                ),
            )),
            (Some(x), _) | (None, Some(x)) => Ok(Some(x.to_vec())),
            (None, None) => Ok(None),
        }
    }

    fn same_shape(&self, op: &str, a: Var, b: Var) -> Result<()> {
        self.node(a, op)?;
        self.node(b, op)?;
        if a.shape() == b.shape() {
            Ok(())
        } else {
            Err(shape_err(
                format!("tape {op}: the right operand {b:?} (no broadcasting)"),
                a.shape(),
                b.shape(),
            ))
        }
    }

    fn binary(
        &mut self,
        op: &'static str,
        a: Var,
        b: Var,
        f: impl Fn(&ArrayViewD<f64>, &ArrayViewD<f64>) -> ArrayD<f64>,
        kind: BinaryKind,
    ) -> Result<Var> {
        self.same_shape(op, a, b)?;
        let names = self.merged_names(op, a, b)?;
        let value = f(
            &self.nodes[a.index].value.view(),
            &self.nodes[b.index].value.view(),
        );
        Ok(self.push(op, Value::new(value, names), &[a, b], || kind))
    }

    /// `a + b`, elementwise (same shapes).
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape or operands with different variable
    /// names; [`GrError::Shape`] if the shapes differ.
    pub fn add(&mut self, a: Var, b: Var) -> Result<Var> {
        self.binary("add", a, b, |x, y| x + y, BinaryKind::Add)
    }

    /// `a − b`, elementwise (same shapes).
    ///
    /// # Errors
    /// As [`Tape::add`].
    pub fn sub(&mut self, a: Var, b: Var) -> Result<Var> {
        self.binary("sub", a, b, |x, y| x - y, BinaryKind::Sub)
    }

    /// `a · b`, elementwise (same shapes).
    ///
    /// # Errors
    /// As [`Tape::add`].
    pub fn mul(&mut self, a: Var, b: Var) -> Result<Var> {
        self.binary("mul", a, b, |x, y| x * y, BinaryKind::Mul)
    }

    fn unary(
        &mut self,
        op: &'static str,
        a: Var,
        f: impl Fn(&ArrayViewD<f64>) -> ArrayD<f64>,
        backward: impl FnOnce() -> Unary,
    ) -> Result<Var> {
        let node = self.node(a, op)?;
        let value = f(&node.value.view());
        let names = node.value.names().map(<[String]>::to_vec);
        Ok(self.push(op, Value::new(value, names), &[a], backward))
    }

    /// `c · a`.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape.
    pub fn scale(&mut self, a: Var, c: f64) -> Result<Var> {
        self.unary("scale", a, |x| x * c, || Unary::Scale(c))
    }

    /// `a · mask`, elementwise, with a constant `mask` that broadcasts to the shape of `a`
    /// (ndarray's rules: e.g. a mask of shape (1, V, 1, 1, 1) weights each variable of boxes
    /// of any size). The mask gets no gradient; it is kept (shared, not copied) only if `a`
    /// requires a gradient.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape; [`GrError::Shape`] if the mask does
    /// not broadcast to the shape of `a`.
    pub fn mask_mul(&mut self, a: Var, mask: impl Into<Arc<ArrayD<f64>>>) -> Result<Var> {
        let mask: Arc<ArrayD<f64>> = mask.into();
        let node = self.node(a, "mask_mul")?;
        let value = {
            let m = mask.broadcast(a.shape()).ok_or_else(|| GrError::Shape {
                what: format!("tape mask_mul: a mask broadcasting to {a:?}"),
                expected: format!("a shape that broadcasts to {:?}", a.shape()),
                got: format!("{:?}", mask.shape()),
            })?;
            &node.value.view() * &m
        };
        let names = node.value.names().map(<[String]>::to_vec);
        Ok(self.push("mask_mul", Value::new(value, names), &[a], || {
            Unary::Mask(mask)
        }))
    }

    /// `a²`, elementwise.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape.
    pub fn square(&mut self, a: Var) -> Result<Var> {
        self.unary("square", a, |x| x.mapv(|v| v * v), || Unary::Square)
    }

    /// `|a|`, elementwise; the derivative at 0 is taken as 0.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape.
    pub fn abs(&mut self, a: Var) -> Result<Var> {
        self.unary("abs", a, |x| x.mapv(f64::abs), || Unary::Abs)
    }

    /// The sum of all elements of `a` (a value of shape `[]`).
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape.
    pub fn sum(&mut self, a: Var) -> Result<Var> {
        let node = self.node(a, "sum")?;
        let s = ArrayD::from_elem(IxDyn(&[]), node.value.view().sum());
        Ok(self.push("sum", Value::Array(s), &[a], || Reduce { mean: false }))
    }

    /// The mean of all elements of `a` (a value of shape `[]`): the sum divided by the number
    /// of elements, as `torch.mean`.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape or a value with no elements.
    pub fn mean(&mut self, a: Var) -> Result<Var> {
        let node = self.node(a, "mean")?;
        if a.is_empty() {
            return Err(tape_err("mean", format!("{a:?} has no elements")));
        }
        let m = node.value.view().sum() / a.len() as f64;
        let s = ArrayD::from_elem(IxDyn(&[]), m);
        Ok(self.push("mean", Value::Array(s), &[a], || Reduce { mean: true }))
    }

    /// The interior of `a`: `g` points cut off both ends of each of its last three (spatial)
    /// axes, e.g. the interior points of boxes (box, variable, x, y, z). The gradient is zero
    /// on the cut-off points.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape; [`GrError::Shape`] if `a` has fewer
    /// than three axes or a spatial axis has no more than `2g` points.
    pub fn interior(&mut self, a: Var, g: usize) -> Result<Var> {
        let node = self.node(a, "interior")?;
        let shape = a.shape();
        let nd = shape.len();
        if nd < 3 || shape[nd - 3..].iter().any(|&n| n <= 2 * g) {
            return Err(GrError::Shape {
                what: format!("tape interior: {a:?} with {g} ghost points per face"),
                expected: format!(
                    "at least 3 axes, the last three with more than {} points",
                    2 * g
                ),
                got: format!("{shape:?}"),
            });
        }
        let ranges: Vec<Range<usize>> = (0..nd)
            .map(|k| {
                if k + 3 >= nd {
                    g..shape[k] - g
                } else {
                    0..shape[k]
                }
            })
            .collect();
        let value = slice_ranges(&node.value.view(), &ranges).to_owned();
        let names = node.value.names().map(<[String]>::to_vec);
        Ok(
            self.push("interior", Value::new(value, names), &[a], || Embed {
                starts: ranges.iter().map(|r| r.start).collect(),
            }),
        )
    }

    /// Entries `range` of axis `axis` of `a` (e.g. the Hamiltonian constraint, output 0 of a
    /// constraint kernel's result, is `slice_axis(c, 1, 0..1)`). Sliced along axis 1, the
    /// variable names are sliced too.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape; [`GrError::Shape`] if `axis` or
    /// `range` is out of bounds or empty.
    pub fn slice_axis(&mut self, a: Var, axis: usize, range: Range<usize>) -> Result<Var> {
        let node = self.node(a, "slice_axis")?;
        let shape = a.shape();
        if axis >= shape.len() || range.start >= range.end || range.end > shape[axis] {
            return Err(GrError::Shape {
                what: format!("tape slice_axis: entries {range:?} of axis {axis} of {a:?}"),
                expected: "an axis of the value and a non-empty range within it".into(),
                got: format!("{shape:?}"),
            });
        }
        let ranges: Vec<Range<usize>> = (0..shape.len())
            .map(|k| {
                if k == axis {
                    range.clone()
                } else {
                    0..shape[k]
                }
            })
            .collect();
        let value = slice_ranges(&node.value.view(), &ranges).to_owned();
        let names = node.value.names().map(|n| {
            if axis == 1 {
                n[range.clone()].to_vec()
            } else {
                n.to_vec()
            }
        });
        Ok(
            self.push("slice_axis", Value::new(value, names), &[a], || Embed {
                starts: ranges.iter().map(|r| r.start).collect(),
            }),
        )
    }

    /// The values `vs` (all of one shape) stacked along a new first axis.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape, no values, or a result with more
    /// than [`MAX_NDIM`] axes; [`GrError::Shape`] if the shapes differ.
    pub fn stack(&mut self, vs: &[Var]) -> Result<Var> {
        let first = *vs
            .first()
            .ok_or_else(|| tape_err("stack", "nothing to stack"))?;
        for &v in vs {
            self.same_shape("stack", first, v)?;
        }
        let mut shape = vec![vs.len()];
        shape.extend_from_slice(first.shape());
        Self::check_ndim("stack", &shape)?;
        let views: Vec<ArrayViewD<f64>> = vs
            .iter()
            .map(|v| self.nodes[v.index].value.view())
            .collect();
        let value = ndarray::stack(Axis(0), &views).map_err(|e| GrError::Shape {
            what: "tape stack".into(),
            expected: format!("{shape:?}"),
            got: e.to_string(),
        })?;
        Ok(self.push("stack", Value::Array(value), vs, || Unstack))
    }

    /// The generated kernel `K` on the interior of every box of `boxes`: one node whose
    /// forward is [`cpu::forward::<K>`](crate::cpu::forward) and whose backward is
    /// [`cpu::adjoint::<K>`](crate::cpu::adjoint) (the generated pointwise adjoint and the transposed
    /// stencils; the gradient covers every point of the boxes, ghosts included).
    ///
    /// `boxes` must carry variable names ([`Tape::input_boxes`], [`Tape::named`], or an
    /// operation on such a variable); the kernel reads its inputs by name. The result has axes
    /// (box, output, x, y, z) over the interior (`N − 2g` points per axis) and carries the
    /// names of the kernel's outputs.
    ///
    /// # Errors
    /// [`GrError::Tape`] for a variable of another tape or without variable names; the errors
    /// of [`cpu::forward`](crate::cpu::forward) (a missing field, bad `dx` or parameters, boxes too small).
    pub fn constraint<K: PointKernel>(
        &mut self,
        boxes: Var,
        dx: f64,
        params: &[f64],
    ) -> Result<Var> {
        self.constraint_on::<K>(Device::Cpu, boxes, dx, params)
    }

    /// [`Tape::constraint`] on `device`: the node's forward is
    /// [`Device::forward::<K>`](Device::forward) and its backward
    /// [`Device::adjoint::<K>`](Device::adjoint), both on `device`.
    ///
    /// # Errors
    /// As [`Tape::constraint`], and for the GPU those of [`Device::forward`].
    pub fn constraint_on<K: PointKernel>(
        &mut self,
        device: Device,
        boxes: Var,
        dx: f64,
        params: &[f64],
    ) -> Result<Var> {
        let op = format!("constraint::<{}>", K::INFO.name);
        let node = self.node(boxes, &op)?;
        let Value::Boxes(b) = &node.value else {
            return Err(tape_err(
                &op,
                format!(
                    "kernel {} needs boxes with variable names, but {boxes:?} has none (record \
                     it with input_boxes, or give it names with named)",
                    K::INFO.name
                ),
            ));
        };
        let out = device.forward::<K>(b, dx, params)?;
        let names = K::INFO.outputs.iter().map(|s| s.to_string()).collect();
        let value = Value::new(out.into_dyn(), Some(names));
        let params = params.to_vec();
        Ok(
            self.push("constraint", value, &[boxes], move || KernelBackward::<K> {
                device,
                dx,
                params,
                _kernel: std::marker::PhantomData,
            }),
        )
    }

    /// Records an operation computed outside the tape: its `value` (with variable `names`,
    /// kept if the value is boxes-shaped with one name per variable), its `operands`, and
    /// its backward (built, and kept, only if an operand requires a gradient).
    ///
    /// ```
    /// use gr_core::tape::{CustomBackward, Tape};
    /// use gr_core::Result;
    /// use ndarray::{arr1, ArrayD, ArrayViewD};
    ///
    /// /// The elements of a vector in reverse order.
    /// fn reversed(a: &ArrayViewD<f64>) -> ArrayD<f64> {
    ///     let mut v: Vec<f64> = a.iter().copied().collect();
    ///     v.reverse();
    ///     ArrayD::from_shape_vec(a.raw_dim(), v).unwrap()
    /// }
    ///
    /// /// Reverses a vector; the backward reverses the cotangent.
    /// struct Reverse;
    /// impl CustomBackward for Reverse {
    ///     fn backward(&self, g: ArrayD<f64>, _: &[ArrayViewD<f64>], _: &[bool])
    ///         -> Result<Vec<Option<ArrayD<f64>>>> {
    ///         Ok(vec![Some(reversed(&g.view()))])
    ///     }
    /// }
    ///
    /// let mut tape = Tape::new();
    /// let x = tape.input(arr1(&[1.0, 2.0, 3.0]), true)?;
    /// let r = reversed(&tape.value(x)?);
    /// let y = tape.custom("reverse", r, None, &[x], || Reverse)?;
    /// let w = tape.constant(arr1(&[1.0, 0.0, 0.0]))?;
    /// let loss = tape.mul(y, w)?;
    /// let loss = tape.sum(loss)?;
    /// let grads = tape.backward(loss)?;
    /// assert_eq!(grads.get(x).unwrap().as_slice().unwrap(), &[0.0, 0.0, 1.0]);
    /// # Ok::<(), gr_core::GrError>(())
    /// ```
    ///
    /// # Errors
    /// [`GrError::Tape`] for an operand of another tape or a value with more than
    /// [`MAX_NDIM`] axes.
    pub fn custom<B: CustomBackward + 'static>(
        &mut self,
        op: &'static str,
        value: ArrayD<f64>,
        names: Option<Vec<String>>,
        operands: &[Var],
        backward: impl FnOnce() -> B,
    ) -> Result<Var> {
        for &v in operands {
            self.node(v, op)?;
        }
        Self::check_ndim(op, value.shape())?;
        let value = Value::new(value, names);
        Ok(self.push(op, value, operands, || Custom(backward())))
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

/// `a` sliced to `ranges` (one per axis).
fn slice_ranges<'a>(a: &ArrayViewD<'a, f64>, ranges: &[Range<usize>]) -> ArrayViewD<'a, f64> {
    let mut v = a.clone();
    for (k, r) in ranges.iter().enumerate() {
        v.slice_axis_inplace(Axis(k), Slice::from(r.clone()));
    }
    v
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

// ---------------------------------------------------------------------------------------------
// Backward states.

/// `named`: the gradient passes through.
struct Identity;

impl Backward for Identity {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        _: &[&Value],
        _: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        Ok(vec![Some(grad)])
    }
}

enum BinaryKind {
    Add,
    Sub,
    Mul,
}

impl Backward for BinaryKind {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        let (na, nb) = (needs[0], needs[1]);
        Ok(match self {
            BinaryKind::Add => match (na, nb) {
                (true, true) => vec![Some(grad.clone()), Some(grad)],
                _ => vec![na.then(|| grad.clone()), nb.then_some(grad)],
            },
            BinaryKind::Sub => {
                let gb = nb.then(|| -&grad);
                vec![na.then_some(grad), gb]
            }
            BinaryKind::Mul => {
                let (a, b) = (inputs[0].view(), inputs[1].view());
                let ga = na.then(|| &grad * &b);
                let gb = nb.then(|| grad * &a);
                vec![ga, gb]
            }
        })
    }
}

/// Elementwise operations of one operand.
enum Unary {
    Scale(f64),
    Mask(Arc<ArrayD<f64>>),
    Square,
    Abs,
}

impl Backward for Unary {
    fn backward(
        &self,
        mut grad: ArrayD<f64>,
        inputs: &[&Value],
        _: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        match self {
            Unary::Scale(c) => grad *= *c,
            Unary::Mask(m) => {
                let shape = grad.shape().to_vec();
                let m = m.broadcast(shape.as_slice()).ok_or_else(|| {
                    shape_err("tape mask_mul backward: the mask".into(), &shape, m.shape())
                })?;
                grad *= &m;
            }
            Unary::Square => grad.zip_mut_with(&inputs[0].view(), |g, &a| *g *= 2.0 * a),
            Unary::Abs => grad.zip_mut_with(&inputs[0].view(), |g, &a| {
                *g *= if a > 0.0 {
                    1.0
                } else if a < 0.0 {
                    -1.0
                } else {
                    0.0
                };
            }),
        }
        Ok(vec![Some(grad)])
    }

    fn saved_bytes(&self) -> usize {
        match self {
            Unary::Mask(m) => m.len() * std::mem::size_of::<f64>(),
            _ => 0,
        }
    }
}

/// `sum` and `mean`: the scalar cotangent spread over the operand.
struct Reduce {
    mean: bool,
}

impl Backward for Reduce {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        _: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        let shape = inputs[0].view().raw_dim();
        let n = shape.size();
        let g = grad.iter().next().copied().unwrap_or(0.0);
        let g = if self.mean { g / n as f64 } else { g };
        Ok(vec![Some(ArrayD::from_elem(shape, g))])
    }
}

/// `interior` and `slice_axis`: the cotangent written into zeros at the slice's offsets.
struct Embed {
    starts: Vec<usize>,
}

impl Backward for Embed {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        _: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        let mut full = ArrayD::zeros(inputs[0].view().raw_dim());
        let ranges: Vec<Range<usize>> = self
            .starts
            .iter()
            .zip(grad.shape())
            .map(|(&s, &n)| s..s + n)
            .collect();
        let mut dst = full.view_mut();
        for (k, r) in ranges.iter().enumerate() {
            dst.slice_axis_inplace(Axis(k), Slice::from(r.clone()));
        }
        dst.assign(&grad);
        Ok(vec![Some(full)])
    }
}

/// `stack`: the cotangent split along the first axis.
struct Unstack;

impl Backward for Unstack {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        _: &[&Value],
        needs: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        Ok(grad
            .axis_iter(Axis(0))
            .zip(needs)
            .map(|(g, &need)| need.then(|| g.to_owned()))
            .collect())
    }
}

/// `constraint::<K>`: the generated adjoint.
struct KernelBackward<K> {
    device: Device,
    dx: f64,
    params: Vec<f64>,
    _kernel: std::marker::PhantomData<fn() -> K>,
}

impl<K: PointKernel> Backward for KernelBackward<K> {
    fn backward(
        &self,
        grad: ArrayD<f64>,
        inputs: &[&Value],
        _: &[bool],
    ) -> Result<Vec<Option<ArrayD<f64>>>> {
        let Value::Boxes(b) = inputs[0] else {
            return Err(tape_err(
                "constraint backward",
                "the input lost its variable names",
            ));
        };
        let out_bar = grad
            .view()
            .into_dimensionality::<Ix5>()
            .map_err(|e| GrError::Shape {
                what: format!("tape backward of kernel {}: the cotangent", K::INFO.name),
                expected: "(box, output, x, y, z)".into(),
                got: e.to_string(),
            })?;
        let (dev, dx) = (self.device, self.dx);
        let g = dev.adjoint::<K>(b, dx, &self.params, out_bar)?;
        Ok(vec![Some(g.into_dyn())])
    }
}
