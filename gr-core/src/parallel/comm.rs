//! The communicator of a run: one process, or the ranks of an MPI job (`mpi` feature).

use std::ops::Range;
#[cfg(feature = "mpi")]
use std::sync::Arc;

#[cfg(not(feature = "mpi"))]
use crate::error::GrError;
use crate::error::Result;

/// The environment variables by which MPI launchers tell a process the size of its job: Open
/// MPI's `mpirun`, MPICH's and Intel MPI's Hydra, and PMIx launchers (Slurm's `srun`).
const LAUNCHER_SIZE_VARS: [&str; 3] = ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE"];

/// The ranks a run is split over, and the communication between them.
///
/// [`Comm::single`] is one process (every operation is local); [`Comm::from_environment`]
/// starts MPI when the process was launched by `mpirun` (or `srun`) and the `mpi` feature is
/// on. Every collective operation must be called by every rank in the same order. MPI is
/// finalised when the last clone of an MPI communicator is dropped.
#[derive(Clone)]
pub struct Comm {
    rank: usize,
    size: usize,
    #[cfg(feature = "mpi")]
    mpi: Option<Arc<mpi_world::World>>,
    #[cfg(not(feature = "mpi"))]
    mpi: Option<std::convert::Infallible>,
}

impl std::fmt::Debug for Comm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Comm")
            .field("rank", &self.rank)
            .field("size", &self.size)
            .field("mpi", &self.mpi.is_some())
            .finish()
    }
}

impl Default for Comm {
    fn default() -> Self {
        Comm::single()
    }
}

/// The job size a launcher announced in the environment (1 if none did).
#[cfg(not(feature = "mpi"))]
fn launcher_size() -> usize {
    LAUNCHER_SIZE_VARS
        .iter()
        .find_map(|v| std::env::var(v).ok()?.trim().parse().ok())
        .unwrap_or(1)
}

impl Comm {
    /// One process: rank 0 of 1.
    #[must_use]
    pub fn single() -> Self {
        Comm {
            rank: 0,
            size: 1,
            mpi: None,
        }
    }

    /// The ranks this process was launched as: MPI's world communicator under `mpirun`
    /// (detected from the launcher's environment variables), one process otherwise.
    ///
    /// # Errors
    /// [`GrError::Parallel`](crate::GrError::Parallel) if a launcher started several ranks but this build has no MPI
    /// (the `mpi` feature), or if MPI does not start.
    pub fn from_environment() -> Result<Self> {
        let launched = LAUNCHER_SIZE_VARS
            .iter()
            .any(|v| std::env::var_os(v).is_some());
        if !launched {
            return Ok(Comm::single());
        }
        #[cfg(feature = "mpi")]
        {
            let world = mpi_world::World::start()?;
            Ok(Comm {
                rank: world.rank,
                size: world.size,
                mpi: Some(Arc::new(world)),
            })
        }
        #[cfg(not(feature = "mpi"))]
        {
            let size = launcher_size();
            if size > 1 {
                return Err(GrError::Parallel {
                    problem: format!(
                        "launched as {size} ranks, but this build has no MPI: each rank would \
                         run the whole job alone"
                    ),
                    fix: "build with MPI (`cargo build --release --features mpi`, needs the \
                          system's MPI, e.g. Debian's libopenmpi-dev and libclang-dev) or run \
                          without mpirun"
                        .into(),
                });
            }
            Ok(Comm::single())
        }
    }

    /// This process's rank, `0..size`.
    #[must_use]
    pub fn rank(&self) -> usize {
        self.rank
    }

    /// The number of ranks.
    #[must_use]
    pub fn size(&self) -> usize {
        self.size
    }

    /// Whether this is rank 0, the one that writes shared files and reports.
    #[must_use]
    pub fn is_root(&self) -> bool {
        self.rank == 0
    }

    /// Whether the run has several ranks.
    #[must_use]
    pub fn is_parallel(&self) -> bool {
        self.size > 1
    }

    /// The items of `0..n` this rank owns: contiguous ranges in rank order, their lengths
    /// differing by at most one.
    #[must_use]
    pub fn shard(&self, n: usize) -> Range<usize> {
        shard(n, self.rank, self.size)
    }

    /// Every rank's `mine`, in rank order, on every rank (lengths may differ).
    #[must_use]
    pub fn all_gather(&self, mine: &[f64]) -> Vec<Vec<f64>> {
        self.gather(mine)
    }

    /// Every rank's rows `mine` (e.g. per-box sums), joined in rank order, on every rank.
    #[must_use]
    pub fn all_gather_rows<const K: usize>(&self, mine: &[[f64; K]]) -> Vec<[f64; K]> {
        self.gather(mine.as_flattened())
            .concat()
            .chunks_exact(K)
            .map(|v| std::array::from_fn(|k| v[k]))
            .collect()
    }

    /// Every rank's bytes `mine`, in rank order, on every rank.
    #[must_use]
    pub fn all_gather_bytes(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        self.gather(mine)
    }

    fn gather<T: Element>(&self, mine: &[T]) -> Vec<Vec<T>> {
        match &self.mpi {
            None => vec![mine.to_vec()],
            #[cfg(feature = "mpi")]
            Some(w) => w.all_gather(mine),
            #[cfg(not(feature = "mpi"))]
            Some(never) => match *never {},
        }
    }

    /// Point-to-point exchange: sends each `(rank, values)` of `sends` and receives into each
    /// `(rank, buffer)` of `recvs` (buffers sized by the caller to what that rank sends), all
    /// non-blocking, and runs `overlap` while the messages are in flight. At most one message
    /// per pair and direction; a rank never sends to itself.
    ///
    /// `overlap` is given a function to call now and then (on the thread that called
    /// `exchange`: it is not `Send`): it lets MPI move the messages along while `overlap`
    /// works (most MPI libraries progress large messages only inside MPI calls).
    pub fn exchange<R>(
        &self,
        sends: &[(usize, Vec<f64>)],
        recvs: &mut [(usize, Vec<f64>)],
        overlap: impl FnOnce(&dyn Fn()) -> R,
    ) -> R {
        match &self.mpi {
            None => {
                debug_assert!(sends.is_empty() && recvs.is_empty());
                overlap(&|| ())
            }
            #[cfg(feature = "mpi")]
            Some(w) => w.exchange(sends, recvs, overlap),
            #[cfg(not(feature = "mpi"))]
            Some(never) => match *never {},
        }
    }

    /// Rank `root`'s `values` on every rank (the others' `values` are replaced, whatever their
    /// length).
    pub fn broadcast(&self, root: usize, values: &mut Vec<f64>) {
        #[cfg(feature = "mpi")]
        if let Some(w) = &self.mpi {
            w.broadcast(root, values);
        }
        let _ = (root, values);
    }

    /// Waits until every rank has called it.
    pub fn barrier(&self) {
        #[cfg(feature = "mpi")]
        if let Some(w) = &self.mpi {
            w.barrier();
        }
    }

    /// Ends the whole job with exit code `code` (MPI_Abort on every rank; the process's exit
    /// with one rank).
    pub fn abort(&self, code: i32) -> ! {
        #[cfg(feature = "mpi")]
        if let Some(w) = &self.mpi {
            w.abort(code);
        }
        std::process::exit(code)
    }
}

/// What [`Comm::all_gather`] and [`Comm::all_gather_bytes`] move.
#[cfg(feature = "mpi")]
trait Element: Copy + Default + mpi::traits::Equivalence {}
/// What [`Comm::all_gather`] and [`Comm::all_gather_bytes`] move.
#[cfg(not(feature = "mpi"))]
trait Element: Copy + Default {}
impl Element for f64 {}
impl Element for u8 {}

/// The items of `0..n` rank `rank` of `size` owns (see [`Comm::shard`]).
#[must_use]
pub fn shard(n: usize, rank: usize, size: usize) -> Range<usize> {
    let size = size.max(1);
    let (q, r) = (n / size, n % size);
    let start = rank * q + rank.min(r);
    start..start + q + usize::from(rank < r)
}

/// The rank that owns item `i` of `0..n` split over `size` ranks ([`shard`]).
#[must_use]
pub fn owner(i: usize, n: usize, size: usize) -> usize {
    let size = size.max(1);
    let (q, r) = (n / size, n % size);
    // The first `r` ranks hold `q + 1` items, the others `q`.
    if i < r * (q + 1) {
        i / (q + 1)
    } else {
        r + (i - r * (q + 1)) / q.max(1)
    }
}

#[cfg(feature = "mpi")]
mod mpi_world {
    //! MPI's world communicator, called from one thread at a time.

    use std::sync::Mutex;

    use mpi::datatype::PartitionMut;
    use mpi::environment::Universe;
    use mpi::traits::*;
    use mpi::Threading;

    use crate::error::{GrError, Result};

    /// The MPI environment and a lock that serialises the calls into it.
    pub(super) struct World {
        universe: Universe,
        lock: Mutex<()>,
        pub(super) rank: usize,
        pub(super) size: usize,
    }

    // SAFETY: MPI is initialised with at least MPI_THREAD_SERIALIZED (checked in `start`):
    // any thread may call it as long as no two do so at once, which `lock` ensures (every
    // call below holds it).
    unsafe impl Send for World {}
    // SAFETY: as for `Send`.
    unsafe impl Sync for World {}

    impl World {
        pub(super) fn start() -> Result<Self> {
            let (universe, threading) = mpi::initialize_with_threading(Threading::Serialized)
                .ok_or_else(|| GrError::Parallel {
                    problem: "MPI is already initialised in this process".into(),
                    fix: "start MPI once (Comm::from_environment)".into(),
                })?;
            if threading < Threading::Serialized {
                return Err(GrError::Parallel {
                    problem: format!(
                        "this MPI library offers thread support {threading:?}, below \
                         MPI_THREAD_SERIALIZED"
                    ),
                    fix: "use an MPI built with thread support (Open MPI and MPICH are)".into(),
                });
            }
            let w = universe.world();
            let (rank, size) = (w.rank() as usize, w.size() as usize);
            Ok(World {
                universe,
                lock: Mutex::new(()),
                rank,
                size,
            })
        }

        fn guard(&self) -> std::sync::MutexGuard<'_, ()> {
            self.lock.lock().unwrap_or_else(|e| e.into_inner())
        }

        pub(super) fn all_gather<T>(&self, mine: &[T]) -> Vec<Vec<T>>
        where
            T: Equivalence + Copy + Default,
        {
            let _g = self.guard();
            let world = self.universe.world();
            let n = mine.len() as mpi::Count;
            let mut counts = vec![0 as mpi::Count; self.size];
            world.all_gather_into(&n, &mut counts[..]);
            let displs: Vec<mpi::Count> = counts
                .iter()
                .scan(0, |acc, &c| {
                    let d = *acc;
                    *acc += c;
                    Some(d)
                })
                .collect();
            let total: usize = counts.iter().map(|&c| c as usize).sum();
            let mut all = vec![T::default(); total];
            {
                let mut part = PartitionMut::new(&mut all[..], &counts[..], &displs[..]);
                world.all_gather_varcount_into(mine, &mut part);
            }
            counts
                .iter()
                .zip(&displs)
                .map(|(&c, &d)| all[d as usize..(d + c) as usize].to_vec())
                .collect()
        }

        pub(super) fn exchange<R>(
            &self,
            sends: &[(usize, Vec<f64>)],
            recvs: &mut [(usize, Vec<f64>)],
            overlap: impl FnOnce(&dyn Fn()) -> R,
        ) -> R {
            let _g = self.guard();
            let world = self.universe.world();
            mpi::request::scope(|scope| {
                let mut sent = Vec::with_capacity(sends.len());
                for (to, values) in sends {
                    sent.push(
                        world
                            .process_at_rank(*to as mpi::Rank)
                            .immediate_send(scope, &values[..]),
                    );
                }
                let mut received = Vec::with_capacity(recvs.len());
                for (from, buffer) in recvs.iter_mut() {
                    received.push(
                        world
                            .process_at_rank(*from as mpi::Rank)
                            .immediate_receive_into(scope, &mut buffer[..]),
                    );
                }
                // A probe enters MPI's progress engine (this thread holds the lock).
                let r = overlap(&|| {
                    let _ = world.any_process().immediate_probe();
                });
                for q in received {
                    q.wait();
                }
                for q in sent {
                    q.wait();
                }
                r
            })
        }

        pub(super) fn broadcast(&self, root: usize, values: &mut Vec<f64>) {
            let _g = self.guard();
            let world = self.universe.world();
            let from = world.process_at_rank(root as mpi::Rank);
            let mut len = values.len() as u64;
            from.broadcast_into(&mut len);
            values.resize(len as usize, 0.0);
            from.broadcast_into(&mut values[..]);
        }

        pub(super) fn barrier(&self) {
            let _g = self.guard();
            self.universe.world().barrier();
        }

        pub(super) fn abort(&self, code: i32) -> ! {
            // No lock: another thread may hold it in a collective that will never end.
            self.universe.world().abort(code)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_cover_the_items_in_order() {
        for n in [0, 1, 5, 16, 17] {
            for size in 1..6 {
                let mut next = 0;
                for r in 0..size {
                    let s = shard(n, r, size);
                    assert_eq!(s.start, next);
                    assert!(s.len() + 1 >= n / size && s.len() <= n / size + 1);
                    for i in s.clone() {
                        assert_eq!(owner(i, n, size), r);
                    }
                    next = s.end;
                }
                assert_eq!(next, n);
            }
        }
    }

    #[test]
    fn one_process_gathers_its_own_values() {
        let c = Comm::single();
        assert_eq!((c.rank(), c.size(), c.is_root()), (0, 1, true));
        assert_eq!(c.all_gather(&[1.0, 2.0]), vec![vec![1.0, 2.0]]);
        assert_eq!(c.exchange(&[], &mut [], |_| 7), 7);
    }
}
