//! Per-pair 3-vectors stored one component per array, so that the pair
//! kernel and the passes over the pairs move eight lanes of a component
//! with one vector load or store instead of gathering them from 24-byte
//! records.

use super::team::{PerShare, split_at_points};
use nalgebra::Vector3;

/// `len` vectors as three arrays of components.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Vec3s([Vec<f64>; 3]);

impl Vec3s {
    pub fn zeros(len: usize) -> Self {
        Self(std::array::from_fn(|_| vec![0.0; len]))
    }

    pub fn len(&self) -> usize {
        self.0[0].len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn get(&self, p: usize) -> Vector3<f64> {
        Vector3::new(self.0[0][p], self.0[1][p], self.0[2][p])
    }

    pub fn set(&mut self, p: usize, v: &Vector3<f64>) {
        for (c, a) in self.0.iter_mut().enumerate() {
            a[p] = v[c];
        }
    }

    pub fn fill_zero(&mut self) {
        for a in &mut self.0 {
            a.fill(0.0);
        }
    }

    /// Heap bytes held.
    pub fn bytes(&self) -> usize {
        self.0.iter().map(|a| a.capacity() * 8).sum()
    }

    /// Entries `range`, mutably.
    pub fn slice_mut(&mut self, range: std::ops::Range<usize>) -> Vec3sMut<'_> {
        let [x, y, z] = &mut self.0;
        Vec3sMut::new(&mut x[range.clone()], &mut y[range.clone()], &mut z[range])
    }

    /// The runs between consecutive `points` (from 0 to the length).
    pub fn split_at_points(&mut self, points: &[usize]) -> PerShare<Vec3sMut<'_>> {
        let [x, y, z] = &mut self.0;
        let [x, y, z] = [x, y, z].map(|c| split_at_points(c, points));
        x.into_iter()
            .zip(y)
            .zip(z)
            .map(|((x, y), z)| Vec3sMut::new(x, y, z))
            .collect()
    }
}

impl FromIterator<Vector3<f64>> for Vec3s {
    fn from_iter<I: IntoIterator<Item = Vector3<f64>>>(iter: I) -> Self {
        let mut out = Self::default();
        for v in iter {
            for (c, a) in out.0.iter_mut().enumerate() {
                a.push(v[c]);
            }
        }
        out
    }
}

/// A mutable run of a [`Vec3s`]: three component slices of one length.
pub struct Vec3sMut<'a>([&'a mut [f64]; 3]);

impl<'a> Vec3sMut<'a> {
    /// The run made of three component slices, which must have one length.
    pub fn new(x: &'a mut [f64], y: &'a mut [f64], z: &'a mut [f64]) -> Self {
        assert!(
            x.len() == y.len() && y.len() == z.len(),
            "components of different lengths"
        );
        Self([x, y, z])
    }

    /// The component slices (x, y, z), of one length.
    pub fn components(&mut self) -> &mut [&'a mut [f64]; 3] {
        &mut self.0
    }

    pub fn into_components(self) -> [&'a mut [f64]; 3] {
        self.0
    }

    pub fn len(&self) -> usize {
        self.0[0].len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline(always)]
    pub fn get(&self, k: usize) -> Vector3<f64> {
        Vector3::new(self.0[0][k], self.0[1][k], self.0[2][k])
    }

    #[inline(always)]
    pub fn set(&mut self, k: usize, v: &Vector3<f64>) {
        self.0[0][k] = v.x;
        self.0[1][k] = v.y;
        self.0[2][k] = v.z;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_round_trip_through_pieces() {
        let v: Vec<Vector3<f64>> = (0..10)
            .map(|k| Vector3::new(k as f64, -(k as f64), 0.5 * k as f64))
            .collect();
        let mut s: Vec3s = v.iter().copied().collect();
        assert_eq!(s.len(), 10);
        assert!((0..10).all(|p| s.get(p) == v[p]));
        let pieces: Vec<Vec<Vector3<f64>>> = s
            .split_at_points(&[0, 4, 8, 10])
            .iter()
            .map(|c| (0..c.len()).map(|k| c.get(k)).collect())
            .collect();
        assert_eq!(
            pieces.iter().map(|p| p.len()).collect::<Vec<_>>(),
            [4, 4, 2]
        );
        assert_eq!(pieces.concat(), v);
        let mut piece = s.slice_mut(3..5);
        piece.set(1, &Vector3::new(7.0, 8.0, 9.0));
        assert_eq!(piece.get(0), v[3]);
        assert_eq!(s.get(4), Vector3::new(7.0, 8.0, 9.0));
        s.fill_zero();
        assert_eq!(s, Vec3s::zeros(10));
        assert_eq!(s.bytes(), 3 * 8 * s.0[0].capacity());
    }
}
