//! The staggered (MAC) grid: a tensor product of three 1-D axes, each uniform
//! (spacing `h`) over a box around the body and geometrically stretched outside it.
//!
//! Layout conventions shared by every module:
//! * axis 0 = x (streamwise), 1 = y (normal), 2 = z (span);
//! * an axis has `n` cells and `n + 1` nodes `nodes[0..=n]`; cell `i` spans
//!   `[nodes[i], nodes[i+1]]`, its centre is `center(i)`, its width `width(i)`;
//! * a 3-D array of shape `[n0, n1, n2]` is stored with index `i + n0 * (j + n1 * k)`
//!   (x fastest);
//! * face component `c` (normal along `c`) sits at node `idx[c]` along `c` and at cell
//!   centres along the other two axes: shape = cells with `+1` along `c`;
//! * edge component `c` (tangent along `c`) sits at a cell centre along `c` and at
//!   nodes along the other two: shape = cells with `+1` along the other two axes.
//!   Interior edges (the unknowns of the stream function; edges lying in the outer
//!   boundary carry `s = 0`) drop the first and last node along the other two axes.

/// One coordinate axis: strictly increasing node coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub nodes: Vec<f64>,
}

/// Parameters of a stretched axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisParams {
    /// Far-field bounds (the domain reaches at least this far).
    pub lo: f64,
    pub hi: f64,
    /// The uniform box `[box_lo, box_hi]` (extended up to one cell so it holds whole cells).
    pub box_lo: f64,
    pub box_hi: f64,
    /// Uniform spacing inside the box.
    pub h: f64,
    /// Geometric growth ratio of successive cells outside the box (> 1).
    pub ratio: f64,
    /// Largest cell width allowed in the stretched part.
    pub max_width: f64,
}

impl Axis {
    /// Builds an axis from its parameters. Cells grow by `ratio` away from the box,
    /// capped at `max_width`, until the far-field bound is passed; the domain
    /// therefore ends at the first node at or beyond `lo` / `hi`.
    pub fn stretched(p: &AxisParams) -> Axis {
        assert!(p.h > 0.0 && p.ratio >= 1.0 && p.max_width >= p.h);
        assert!(p.lo <= p.box_lo && p.box_lo < p.box_hi && p.box_hi <= p.hi);
        let nbox = ((p.box_hi - p.box_lo) / p.h - 1e-9).ceil().max(1.0) as usize;
        let mut right = Vec::new();
        let mut w = p.h;
        let mut pos = p.box_lo + nbox as f64 * p.h;
        while pos < p.hi - 1e-12 {
            w = (w * p.ratio).min(p.max_width);
            pos += w;
            right.push(pos);
        }
        let mut left = Vec::new();
        let mut w = p.h;
        let mut pos = p.box_lo;
        while pos > p.lo + 1e-12 {
            w = (w * p.ratio).min(p.max_width);
            pos -= w;
            left.push(pos);
        }
        let mut nodes: Vec<f64> = left.into_iter().rev().collect();
        nodes.extend((0..=nbox).map(|i| p.box_lo + i as f64 * p.h));
        nodes.extend(right);
        Axis { nodes }
    }

    /// A uniform axis of `n` cells on `[lo, hi]`.
    pub fn uniform(lo: f64, hi: f64, n: usize) -> Axis {
        let h = (hi - lo) / n as f64;
        Axis {
            nodes: (0..=n).map(|i| lo + i as f64 * h).collect(),
        }
    }

    /// Number of cells.
    pub fn n(&self) -> usize {
        self.nodes.len() - 1
    }
    /// Centre of cell `i`.
    pub fn center(&self, i: usize) -> f64 {
        0.5 * (self.nodes[i] + self.nodes[i + 1])
    }
    /// Width of cell `i` (primal length along this axis).
    pub fn width(&self, i: usize) -> f64 {
        self.nodes[i + 1] - self.nodes[i]
    }
    /// Dual width at node `i`: distance between the neighbouring cell centres,
    /// half a cell at the two ends.
    pub fn dual_width(&self, i: usize) -> f64 {
        let n = self.n();
        let left = if i > 0 { 0.5 * self.width(i - 1) } else { 0.0 };
        let right = if i < n { 0.5 * self.width(i) } else { 0.0 };
        left + right
    }
    /// All cell widths.
    pub fn widths(&self) -> Vec<f64> {
        (0..self.n()).map(|i| self.width(i)).collect()
    }
    /// All dual widths (length `n + 1`).
    pub fn dual_widths(&self) -> Vec<f64> {
        (0..=self.n()).map(|i| self.dual_width(i)).collect()
    }
    /// All cell centres.
    pub fn centers(&self) -> Vec<f64> {
        (0..self.n()).map(|i| self.center(i)).collect()
    }
}

/// The tensor-product grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub axes: [Axis; 3],
}

/// Linear index of `(i, j, k)` in an array of shape `s`.
#[inline(always)]
pub fn lin(s: [usize; 3], i: usize, j: usize, k: usize) -> usize {
    i + s[0] * (j + s[1] * k)
}

/// Number of entries of an array of shape `s`.
#[inline(always)]
pub fn count(s: [usize; 3]) -> usize {
    s[0] * s[1] * s[2]
}

impl Grid {
    pub fn new(axes: [Axis; 3]) -> Grid {
        Grid { axes }
    }
    /// Cells per axis.
    pub fn cells(&self) -> [usize; 3] {
        [self.axes[0].n(), self.axes[1].n(), self.axes[2].n()]
    }
    /// Total number of cells.
    pub fn num_cells(&self) -> usize {
        count(self.cells())
    }
    /// Shape of the face component `c`.
    pub fn face_shape(&self, c: usize) -> [usize; 3] {
        let mut s = self.cells();
        s[c] += 1;
        s
    }
    /// Shape of the (full) edge component `c`.
    pub fn edge_shape(&self, c: usize) -> [usize; 3] {
        let mut s = self.cells();
        for (d, sd) in s.iter_mut().enumerate() {
            if d != c {
                *sd += 1;
            }
        }
        s
    }
    /// Shape of the interior edge component `c` (boundary-tangential edges dropped).
    pub fn interior_edge_shape(&self, c: usize) -> [usize; 3] {
        let mut s = self.cells();
        for (d, sd) in s.iter_mut().enumerate() {
            if d != c {
                *sd -= 1;
            }
        }
        s
    }
    /// Position of face `c` at `idx`.
    pub fn face_pos(&self, c: usize, idx: [usize; 3]) -> [f64; 3] {
        let mut p = [0.0; 3];
        for d in 0..3 {
            p[d] = if d == c {
                self.axes[d].nodes[idx[d]]
            } else {
                self.axes[d].center(idx[d])
            };
        }
        p
    }
    /// Primal area of face `c` at `idx` (product of the cell widths across it).
    pub fn face_area(&self, c: usize, idx: [usize; 3]) -> f64 {
        let (a, b) = ((c + 1) % 3, (c + 2) % 3);
        self.axes[a].width(idx[a]) * self.axes[b].width(idx[b])
    }
    /// Position of full edge `c` at `idx`.
    pub fn edge_pos(&self, c: usize, idx: [usize; 3]) -> [f64; 3] {
        let mut p = [0.0; 3];
        for d in 0..3 {
            p[d] = if d == c {
                self.axes[d].center(idx[d])
            } else {
                self.axes[d].nodes[idx[d]]
            };
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stretched_axis_is_uniform_in_box_and_reaches_far_field() {
        let p = AxisParams {
            lo: -4.0,
            hi: 6.0,
            box_lo: -0.3,
            box_hi: 1.3,
            h: 0.04,
            ratio: 1.05,
            max_width: 0.5,
        };
        let a = Axis::stretched(&p);
        assert!(a.nodes[0] <= -4.0 && *a.nodes.last().unwrap() >= 6.0);
        for w in a.nodes.windows(2) {
            assert!(w[1] > w[0]);
        }
        let i0 = a
            .nodes
            .iter()
            .position(|&x| (x - -0.3).abs() < 1e-12)
            .unwrap();
        for i in i0..i0 + 40 {
            assert!((a.width(i) - 0.04).abs() < 1e-12);
        }
        let dual: f64 = a.dual_widths().iter().sum();
        let prim: f64 = a.widths().iter().sum();
        assert!((dual - prim).abs() < 1e-12);
    }
}
