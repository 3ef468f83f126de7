//! The ghost cells of a rank's boxes whose sources are other ranks' valid cells: which
//! values each pair of ranks exchanges, their messages, and the received values' place.

use crate::parallel::{owner, Comm};

use super::boundary::{GhostCopy, Layout};

/// A ghost cell filled from another rank: its box (counted from the rank's first box), its
/// offset in the box and the axes on which its source is mirrored.
#[derive(Clone, Copy, Debug)]
struct Incoming {
    local_box: u32,
    dst: u32,
    mirrored: u8,
}

/// A valid cell another rank needs: its box (counted from the rank's first box) and offset.
#[derive(Clone, Copy, Debug)]
struct Outgoing {
    local_box: u32,
    src: u32,
}

/// The values sent to, or received from, one rank (the rank first).
pub(super) type Message = (usize, Vec<f64>);

/// The exchange of one rank's ghost cells with the other ranks (module documentation).
#[derive(Clone, Debug)]
pub(super) struct Halo {
    comm: Comm,
    /// Per rank sending to this one (ascending), the cells it fills, in the order it sends.
    incoming: Vec<(usize, Vec<Incoming>)>,
    /// Per rank this one sends to (ascending), the cells it sends, in that rank's order.
    outgoing: Vec<(usize, Vec<Outgoing>)>,
}

impl Halo {
    /// From the ghost sources of the boxes rank `comm.rank()` holds (`own`, its
    /// [`Comm::shard`] of the grid's `nb` boxes, in order) and of every other box that may
    /// need one of them (`others`, ascending): the copies of this rank's boxes whose sources
    /// it holds (`src_box` counted from its first box), and the halo exchange of the others.
    /// Both sides of a pair list their cells in the same order: by the receiving rank's
    /// boxes, then by source.
    pub(super) fn split(
        own: &[Vec<GhostCopy>],
        others: &[(usize, Vec<GhostCopy>)],
        nb: usize,
        comm: &Comm,
    ) -> (Vec<Vec<GhostCopy>>, Halo) {
        let size = comm.size();
        let mine = comm.shard(nb);
        let first = mine.start as u32;
        let mut incoming: Vec<Vec<Incoming>> = vec![Vec::new(); size];
        let per_box = own
            .iter()
            .enumerate()
            .map(|(b, copies)| {
                let mut local = Vec::new();
                for c in copies {
                    if mine.contains(&(c.src_box as usize)) {
                        local.push(GhostCopy {
                            src_box: c.src_box - first,
                            ..*c
                        });
                    } else {
                        incoming[owner(c.src_box as usize, nb, size)].push(Incoming {
                            local_box: b as u32,
                            dst: c.dst,
                            mirrored: c.mirrored,
                        });
                    }
                }
                local
            })
            .collect();
        // The boxes of `others` are ascending, so each rank's are consecutive.
        let mut outgoing: Vec<(usize, Vec<Outgoing>)> = Vec::new();
        for (q, copies) in others {
            let to = owner(*q, nb, size);
            let cells = copies
                .iter()
                .filter(|c| mine.contains(&(c.src_box as usize)))
                .map(|c| Outgoing {
                    local_box: c.src_box - first,
                    src: c.src,
                });
            match outgoing.last_mut() {
                Some((r, out)) if *r == to => out.extend(cells),
                _ => outgoing.push((to, cells.collect())),
            }
        }
        outgoing.retain(|(_, cells)| !cells.is_empty());
        let incoming = incoming
            .into_iter()
            .enumerate()
            .filter(|(_, cells)| !cells.is_empty())
            .collect();
        (
            per_box,
            Halo {
                comm: comm.clone(),
                incoming,
                outgoing,
            },
        )
    }

    /// The communicator of the exchange.
    pub(super) fn comm(&self) -> &Comm {
        &self.comm
    }

    /// The boxes (counted from the rank's first box) with a ghost cell filled from another
    /// rank, ascending.
    pub(super) fn receiving_boxes(&self) -> Vec<usize> {
        let mut boxes: Vec<usize> = self
            .incoming
            .iter()
            .flat_map(|(_, cells)| cells.iter().map(|c| c.local_box as usize))
            .collect();
        boxes.sort_unstable();
        boxes.dedup();
        boxes
    }

    /// The messages to the other ranks: per rank, the values of the cells it needs of the
    /// rank's boxes `boxes`, and buffers for the messages from the others.
    pub(super) fn messages(&self, boxes: &Layout) -> (Vec<Message>, Vec<Message>) {
        let (nv, box_len, var_len) = (boxes.signs.len(), boxes.box_len, boxes.var_len);
        let sends = self
            .outgoing
            .iter()
            .map(|(q, cells)| {
                let mut buf = Vec::with_capacity(cells.len() * nv);
                for c in cells {
                    let at = c.local_box as usize * box_len + c.src as usize;
                    buf.extend((0..nv).map(|v| boxes.data[at + v * var_len]));
                }
                (*q, buf)
            })
            .collect();
        let recvs = self
            .incoming
            .iter()
            .map(|(q, cells)| (*q, vec![0.0; cells.len() * nv]))
            .collect();
        (sends, recvs)
    }

    /// Writes the received values `recvs` (of [`Halo::messages`], after the exchange) into
    /// the ghost cells of `boxes`, with their parity signs.
    pub(super) fn unpack(&self, recvs: &[Message], boxes: Layout) {
        let Layout {
            data,
            signs,
            box_len,
            var_len,
        } = boxes;
        let nv = signs.len();
        for ((_, cells), (_, buf)) in self.incoming.iter().zip(recvs) {
            for (c, values) in cells.iter().zip(buf.chunks_exact(nv.max(1))) {
                let at = c.local_box as usize * box_len + c.dst as usize;
                for (v, (&x, s)) in values.iter().zip(&signs).enumerate() {
                    data[at + v * var_len] = s[c.mirrored as usize] * x;
                }
            }
        }
    }

    /// Sets the ghost cells filled from other ranks to 0 in every variable.
    pub(super) fn zero(&self, data: &mut [f64], box_len: usize, var_len: usize) {
        for (_, cells) in &self.incoming {
            for c in cells {
                let at = c.local_box as usize * box_len + c.dst as usize;
                for v in 0..box_len / var_len.max(1) {
                    data[at + v * var_len] = 0.0;
                }
            }
        }
    }
}
