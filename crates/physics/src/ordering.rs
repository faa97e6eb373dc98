//! A fill-reducing order for the sparse factorization of a contact
//! network's stiffness, by nested dissection on the particles' positions:
//! halve the particles at the median of their widest coordinate, take the
//! fewest particles that leave no contact between the halves as their
//! separator, and order each half (recursively) before it. Eliminating a
//! separator last keeps the two halves' factors apart, so the fill grows
//! with the separators' area (about N^(2/3) particles in 3D).
//!
//! In a periodic cell the first cut along an axis also cuts across the
//! cell's boundary: the contacts that wrap around join the two halves as
//! well, and the separator covers them by the same rule (two planes there,
//! one afterwards). On the paper's N = 4000 state this order's factor has
//! a fifth fewer entries than faer's approximate minimum degree
//! (docs/linear-response.md, "Cost").

use nalgebra::Vector3;

/// Parts of at most this many particles are not cut again.
const LEAF: usize = 16;
const NONE: u32 = u32::MAX;

/// The order in which to eliminate `particles`' unknowns (each particle's
/// together): every entry of `particles` once, each separator after the
/// parts it separates. `positions` are scaled (cell) coordinates, any
/// periodic image; `contacts` the network's pairs. Deterministic: ties go
/// by index.
pub fn nested_dissection(
    positions: &[Vector3<f64>],
    contacts: &[(u32, u32)],
    particles: &[u32],
) -> Vec<u32> {
    let n = positions.len();
    let mut neighbours = vec![Vec::new(); n];
    for &(i, j) in contacts {
        neighbours[i as usize].push(j);
        neighbours[j as usize].push(i);
    }
    let mut dissection = Dissection {
        positions: positions.iter().map(|s| s.map(|v| v - v.floor())).collect(),
        neighbours,
        side: vec![Side::Out; n],
        partner: vec![NONE; n],
        visited: vec![0; n],
        stamp: 0,
        order: Vec::with_capacity(particles.len()),
    };
    dissection.order_part(particles.to_vec());
    dissection.order
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    /// Not in the part being cut.
    Out,
    Low,
    High,
}

struct Dissection {
    positions: Vec<Vector3<f64>>,
    neighbours: Vec<Vec<u32>>,
    /// Scratch, per particle: its half of the part being cut, its partner
    /// in the matching of the contacts that cross, and the last search
    /// that visited it.
    side: Vec<Side>,
    partner: Vec<u32>,
    visited: Vec<u32>,
    stamp: u32,
    order: Vec<u32>,
}

impl Dissection {
    fn order_part(&mut self, mut part: Vec<u32>) {
        if part.len() <= LEAF {
            self.order.extend(part);
            return;
        }
        let axis = self.widest_axis(&part);
        part.sort_by(|&a, &b| {
            let (sa, sb) = (
                self.positions[a as usize][axis],
                self.positions[b as usize][axis],
            );
            sa.total_cmp(&sb).then(a.cmp(&b))
        });
        let half = part.len() / 2;
        for (k, &p) in part.iter().enumerate() {
            self.side[p as usize] = if k < half { Side::Low } else { Side::High };
        }
        let separator = self.separator(&part);
        for &p in &separator {
            self.side[p as usize] = Side::Out;
        }
        let (mut low, mut high) = (Vec::new(), Vec::new());
        for &p in &part {
            match self.side[p as usize] {
                Side::Low => low.push(p),
                Side::High => high.push(p),
                Side::Out => {}
            }
            self.side[p as usize] = Side::Out;
            self.partner[p as usize] = NONE;
        }
        self.order_part(low);
        self.order_part(high);
        self.order.extend(separator);
    }

    /// The fewest particles that touch every contact between the halves: a
    /// minimum vertex cover of those contacts' bipartite graph, from a
    /// maximum matching (Konig's theorem). Never more than the particles of
    /// either half that touch the other.
    fn separator(&mut self, part: &[u32]) -> Vec<u32> {
        let low: Vec<u32> = part
            .iter()
            .copied()
            .filter(|&p| self.side[p as usize] == Side::Low && self.crossing(p).next().is_some())
            .collect();
        for &p in &low {
            self.stamp += 1;
            self.augment(p);
        }
        // Konig: search alternating paths from the unmatched low particles
        // (out along any crossing contact, back along the matching); the
        // cover is the low particles not reached and the high ones reached
        self.stamp += 1;
        let mut frontier: Vec<u32> = low
            .iter()
            .copied()
            .filter(|&p| self.partner[p as usize] == NONE)
            .collect();
        for &p in &frontier {
            self.visited[p as usize] = self.stamp;
        }
        let mut reached_high = Vec::new();
        while let Some(p) = frontier.pop() {
            let crossing: Vec<u32> = self.crossing(p).collect();
            for q in crossing {
                if self.visited[q as usize] == self.stamp {
                    continue;
                }
                self.visited[q as usize] = self.stamp;
                reached_high.push(q);
                let back = self.partner[q as usize];
                if back != NONE && self.visited[back as usize] != self.stamp {
                    self.visited[back as usize] = self.stamp;
                    frontier.push(back);
                }
            }
        }
        let mut cover: Vec<u32> = low
            .into_iter()
            .filter(|&p| self.visited[p as usize] != self.stamp)
            .collect();
        reached_high.sort_unstable();
        cover.extend(reached_high);
        cover
    }

    /// The high particles in contact with the low particle `p`.
    fn crossing(&self, p: u32) -> impl Iterator<Item = u32> + '_ {
        self.neighbours[p as usize]
            .iter()
            .copied()
            .filter(|&q| self.side[q as usize] == Side::High)
    }

    /// An augmenting path from the low particle `p` (Kuhn's algorithm;
    /// its depth is bounded by the separator's size, a few hundred).
    fn augment(&mut self, p: u32) -> bool {
        let crossing: Vec<u32> = self.crossing(p).collect();
        for q in crossing {
            if self.visited[q as usize] == self.stamp {
                continue;
            }
            self.visited[q as usize] = self.stamp;
            let other = self.partner[q as usize];
            if other == NONE || self.augment(other) {
                self.partner[q as usize] = p;
                self.partner[p as usize] = q;
                return true;
            }
        }
        false
    }

    /// The axis along which the part spreads most (scaled coordinates).
    fn widest_axis(&self, part: &[u32]) -> usize {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for &p in part {
            let s = &self.positions[p as usize];
            lo = lo.inf(s);
            hi = hi.sup(s);
        }
        let spread = hi - lo;
        (0..3)
            .max_by(|&a, &b| spread[a].total_cmp(&spread[b]).then(b.cmp(&a)))
            .expect("three axes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A simple cubic lattice of m^3 sites with its six neighbours each,
    /// periodic.
    fn lattice(m: usize) -> (Vec<Vector3<f64>>, Vec<(u32, u32)>) {
        let index = |a: usize, b: usize, c: usize| ((a % m) * m * m + (b % m) * m + c % m) as u32;
        let mut positions = Vec::new();
        let mut contacts = Vec::new();
        for a in 0..m {
            for b in 0..m {
                for c in 0..m {
                    positions.push(Vector3::new(a as f64, b as f64, c as f64) / m as f64);
                    let p = index(a, b, c);
                    contacts.push((p, index(a + 1, b, c)));
                    contacts.push((p, index(a, b + 1, c)));
                    contacts.push((p, index(a, b, c + 1)));
                }
            }
        }
        (positions, contacts)
    }

    /// Every particle once; and the order is a dissection with minimal
    /// separators: the cut between the lattice's halves crosses 2 m^2
    /// disjoint contacts (m^2 at the cut, m^2 where the cell wraps), so
    /// no separator has fewer particles, and the last 2 m^2 of the order
    /// already leave the rest in two parts with no contact between them.
    #[test]
    fn the_order_is_a_permutation_whose_top_separator_splits_the_lattice() {
        let m = 8;
        let (positions, contacts) = lattice(m);
        let all: Vec<u32> = (0..(m * m * m) as u32).collect();
        let order = nested_dissection(&positions, &contacts, &all);
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, all);
        let top = 2 * m * m;
        let kept = &order[..order.len() - top];
        let removed: std::collections::HashSet<u32> =
            order[order.len() - top..].iter().copied().collect();
        let mut component = vec![usize::MAX; m * m * m];
        let mut count = 0;
        for &start in kept {
            if component[start as usize] != usize::MAX {
                continue;
            }
            let mut stack = vec![start];
            component[start as usize] = count;
            while let Some(p) = stack.pop() {
                for &(i, j) in &contacts {
                    let q = if i == p {
                        j
                    } else if j == p {
                        i
                    } else {
                        continue;
                    };
                    if !removed.contains(&q) && component[q as usize] == usize::MAX {
                        component[q as usize] = count;
                        stack.push(q);
                    }
                }
            }
            count += 1;
        }
        assert_eq!(count, 2, "the top separator leaves {count} parts");
    }

    /// A cut where each half's boundary has three particles but two cover
    /// every crossing contact: the low particle 0 touches the high 4 and
    /// 5, the high 3 touches the low 1 and 2, and 0 touches 3. The
    /// separator is {0, 3}, not either boundary.
    #[test]
    fn the_separator_is_a_minimum_cover_not_a_boundary() {
        let contacts = [(0, 4), (0, 5), (3, 1), (3, 2), (0, 3), (1, 6), (4, 7)];
        let n = 8;
        let mut neighbours = vec![Vec::new(); n];
        for &(i, j) in &contacts {
            neighbours[i as usize].push(j);
            neighbours[j as usize].push(i);
        }
        let low = [0, 1, 2, 6];
        let mut dissection = Dissection {
            positions: vec![Vector3::zeros(); n],
            neighbours,
            side: (0..n as u32)
                .map(|p| {
                    if low.contains(&p) {
                        Side::Low
                    } else {
                        Side::High
                    }
                })
                .collect(),
            partner: vec![NONE; n],
            visited: vec![0; n],
            stamp: 0,
            order: Vec::new(),
        };
        let part: Vec<u32> = (0..n as u32).collect();
        let mut separator = dissection.separator(&part);
        separator.sort_unstable();
        assert_eq!(separator, vec![0, 3]);
    }
}
