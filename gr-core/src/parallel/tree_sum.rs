//! Sums over items split across ranks that give the same bits for any number of ranks.
//!
//! Floating-point addition is not associative, so a sum of per-rank partial sums changes in
//! its last bits with the number of ranks. [`tree_sum`] adds the items `0..n` in one fixed
//! binary tree instead (node `[l, r)` is the sum of its halves `[l, m)` and `[m, r)`,
//! `m = l + (r − l)/2`): a node whose items are on one rank is summed there, a node that
//! spans ranks is assembled from its halves by the rank of its first item, and rank 0
//! broadcasts the root. The result is the same on every rank and for every split of the
//! items, one rank included.

use std::collections::HashMap;

use super::Comm;

/// The midpoint that splits the tree node `[l, r)`.
fn mid(l: usize, r: usize) -> usize {
    l + (r - l) / 2
}

/// `a + b` element by element (the left operand is always the left child).
fn add(mut a: Vec<f64>, b: &[f64]) -> Vec<f64> {
    assert_eq!(a.len(), b.len(), "tree_sum: items of different lengths");
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
    a
}

/// The sum of the whole node `[l, r)` (its halves in parallel).
fn node<F, E>(l: usize, r: usize, item: &F) -> Result<Vec<f64>, E>
where
    F: Fn(usize) -> Result<Vec<f64>, E> + Sync,
    E: Send,
{
    if r - l == 1 {
        return item(l);
    }
    let m = mid(l, r);
    let (a, b) = rayon::join(|| node(l, m, item), || node(m, r, item));
    Ok(add(a?, &b?))
}

/// The nodes of the tree over `[l, r)` (at depth `depth`) whose items are on more than one
/// rank, with their depths.
fn split_nodes(
    l: usize,
    r: usize,
    depth: usize,
    owner: &impl Fn(usize) -> usize,
    out: &mut Vec<(usize, usize, usize)>,
) {
    if r - l < 2 || owner(l) == owner(r - 1) {
        return;
    }
    out.push((l, r, depth));
    let m = mid(l, r);
    split_nodes(l, m, depth + 1, owner, out);
    split_nodes(m, r, depth + 1, owner, out);
}

/// `Σ item(i)` over `i` in `0..n`, element by element (every item has the same length), in
/// the fixed tree of the module documentation: this rank evaluates the items
/// [`Comm::shard`]`(n)` (in parallel), and every rank returns the same sum, identical to
/// that of one rank. A collective operation; with `n = 0` the sum is empty.
///
/// A node whose items are on one rank is summed there. A node whose items span ranks is
/// assembled by the rank of its first item, which receives its right half from the rank of
/// that half's first item; the nodes are assembled level by level from the deepest, one
/// message per pair of ranks and level, so each rank sends and receives O(log n) vectors.
/// Rank 0 then holds the root and broadcasts it.
///
/// # Errors
/// The first error of this rank's items (the other ranks are then left waiting in the
/// exchange: end the job, [`Comm::abort`]).
pub fn tree_sum<F, E>(comm: &Comm, n: usize, item: F) -> Result<Vec<f64>, E>
where
    F: Fn(usize) -> Result<Vec<f64>, E> + Sync,
    E: Send,
{
    if n == 0 {
        return Ok(Vec::new());
    }
    if !comm.is_parallel() {
        return node(0, n, &item);
    }
    assemble(comm, n, &item)
}

/// What [`assemble`] needs of a communicator.
trait Transport {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    fn exchange(&self, sends: &[(usize, Vec<f64>)], recvs: &mut [(usize, Vec<f64>)]);
    fn broadcast(&self, root: usize, values: &mut Vec<f64>);
}

impl Transport for Comm {
    fn rank(&self) -> usize {
        Comm::rank(self)
    }
    fn size(&self) -> usize {
        Comm::size(self)
    }
    fn exchange(&self, sends: &[(usize, Vec<f64>)], recvs: &mut [(usize, Vec<f64>)]) {
        Comm::exchange(self, sends, recvs, |_| ());
    }
    fn broadcast(&self, root: usize, values: &mut Vec<f64>) {
        Comm::broadcast(self, root, values);
    }
}

/// The several-rank part of [`tree_sum`] (its documentation).
fn assemble<T, F, E>(comm: &T, n: usize, item: &F) -> Result<Vec<f64>, E>
where
    T: Transport,
    F: Fn(usize) -> Result<Vec<f64>, E> + Sync,
    E: Send,
{
    let (me, size) = (comm.rank(), comm.size());
    let owner = |i: usize| super::owner(i, n, size);
    let mut split = Vec::new();
    split_nodes(0, n, 0, &owner, &mut split);
    let deepest = split.iter().map(|&(_, _, d)| d).max().unwrap_or(0);
    // The split nodes this rank has assembled, until they are used.
    let mut assembled: HashMap<(usize, usize), Vec<f64>> = HashMap::new();
    let value = |l: usize, r: usize, assembled: &mut HashMap<_, _>| match assembled.remove(&(l, r))
    {
        Some(v) => Ok(v),
        None => node(l, r, item),
    };
    for depth in (0..=deepest).rev() {
        let level: Vec<(usize, usize)> = split
            .iter()
            .filter(|&&(_, _, d)| d == depth)
            .map(|&(l, r, _)| (l, r))
            .collect();
        let mut sends = Vec::new();
        let mut waiting = Vec::new();
        let mut recvs = Vec::new();
        for &(l, r) in &level {
            let m = mid(l, r);
            let (left_rank, right_rank) = (owner(l), owner(m));
            if right_rank == me && left_rank != me {
                sends.push((left_rank, value(m, r, &mut assembled)?));
            } else if left_rank == me {
                let left = value(l, m, &mut assembled)?;
                if right_rank == me {
                    let right = value(m, r, &mut assembled)?;
                    assembled.insert((l, r), add(left, &right));
                } else {
                    recvs.push((right_rank, vec![0.0; left.len()]));
                    waiting.push((l, r, left));
                }
            }
        }
        comm.exchange(&sends, &mut recvs);
        for ((l, r, left), (_, right)) in waiting.into_iter().zip(&recvs) {
            assembled.insert((l, r), add(left, right));
        }
    }
    let mut root = if me == 0 {
        value(0, n, &mut assembled)?
    } else {
        Vec::new()
    };
    comm.broadcast(0, &mut root);
    Ok(root)
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::sync::mpsc::{channel, Receiver, Sender};

    use super::*;

    /// Ranks as threads, messages through channels (in order per pair of ranks).
    struct Threads {
        rank: usize,
        to: Vec<Sender<(usize, Vec<f64>)>>,
        inbox: Receiver<(usize, Vec<f64>)>,
        early: RefCell<Vec<(usize, Vec<f64>)>>,
    }

    impl Threads {
        fn receive_from(&self, q: usize) -> Vec<f64> {
            let mut early = self.early.borrow_mut();
            if let Some(i) = early.iter().position(|(from, _)| *from == q) {
                return early.remove(i).1;
            }
            loop {
                let (from, v) = self.inbox.recv().unwrap();
                if from == q {
                    return v;
                }
                early.push((from, v));
            }
        }
    }

    impl Transport for Threads {
        fn rank(&self) -> usize {
            self.rank
        }
        fn size(&self) -> usize {
            self.to.len()
        }
        fn exchange(&self, sends: &[(usize, Vec<f64>)], recvs: &mut [(usize, Vec<f64>)]) {
            for (q, v) in sends {
                self.to[*q].send((self.rank, v.clone())).unwrap();
            }
            for (q, buf) in recvs.iter_mut() {
                let v = self.receive_from(*q);
                assert_eq!(v.len(), buf.len());
                *buf = v;
            }
        }
        fn broadcast(&self, root: usize, values: &mut Vec<f64>) {
            if self.rank == root {
                for (_, to) in self.to.iter().enumerate().filter(|(q, _)| *q != root) {
                    to.send((root, values.clone())).unwrap();
                }
            } else {
                *values = self.receive_from(root);
            }
        }
    }

    /// `assemble` on `size` ranks as threads: every rank's result.
    fn on_threads(size: usize, n: usize, item: fn(usize) -> Vec<f64>) -> Vec<Vec<f64>> {
        let (to, inboxes): (Vec<_>, Vec<_>) = (0..size).map(|_| channel()).unzip();
        std::thread::scope(|scope| {
            let handles: Vec<_> = inboxes
                .into_iter()
                .enumerate()
                .map(|(rank, inbox)| {
                    let t = Threads {
                        rank,
                        to: to.clone(),
                        inbox,
                        early: RefCell::new(Vec::new()),
                    };
                    scope.spawn(move || assemble(&t, n, &|i| Ok::<_, ()>(item(i))).unwrap())
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        })
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn every_number_of_ranks_gives_the_same_bits() {
        // Terms of very different sizes, so that the order of the additions shows.
        fn item(i: usize) -> Vec<f64> {
            vec![
                (1.0 + i as f64).powi(7) * 1e-9 + 0.1 * i as f64,
                1.0 / (1.0 + i as f64),
            ]
        }
        for n in [1, 2, 5, 23, 64] {
            let one = tree_sum(&Comm::single(), n, |i| Ok::<_, ()>(item(i))).unwrap();
            for size in 2..=7 {
                for (rank, got) in on_threads(size, n, item).iter().enumerate() {
                    assert_eq!(bits(got), bits(&one), "n = {n}, rank {rank} of {size}");
                }
            }
            // It is the sum (against a plain one, to rounding).
            let plain: f64 = (0..n).map(|i| item(i)[0]).sum();
            assert!((one[0] - plain).abs() <= 1e-12 * plain.abs());
        }
    }

    #[test]
    fn an_item_error_is_returned() {
        let r = tree_sum(&Comm::single(), 5, |i| {
            if i == 3 {
                Err(i)
            } else {
                Ok(vec![1.0])
            }
        });
        assert_eq!(r, Err(3));
        assert!(tree_sum(&Comm::single(), 0, |_| Ok::<_, ()>(vec![1.0]))
            .unwrap()
            .is_empty());
    }
}
