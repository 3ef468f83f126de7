//! Operations on whole arrays: renaming, elementwise sums, products and functions, the
//! reductions, slices and stacking, each with its backward state.

use std::ops::Range;
use std::sync::Arc;

use ndarray::{ArrayD, ArrayViewD, Axis, Dimension, IxDyn, Slice};

use crate::error::{GrError, Result};

use super::{is_boxes_shape, shape_err, tape_err, Backward, Tape, Value, Var};

impl Tape {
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
    /// than [`MAX_NDIM`](super::MAX_NDIM) axes; [`GrError::Shape`] if the shapes differ.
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
}

/// `a` sliced to `ranges` (one per axis).
fn slice_ranges<'a>(a: &ArrayViewD<'a, f64>, ranges: &[Range<usize>]) -> ArrayViewD<'a, f64> {
    let mut v = a.clone();
    for (k, r) in ranges.iter().enumerate() {
        v.slice_axis_inplace(Axis(k), Slice::from(r.clone()));
    }
    v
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
