//! The immersed body: Lagrangian points with surface weights, built by a shape's
//! constructor.
//!
//! A [`Body`] is what the immersed boundary needs and nothing more: the points, their
//! surface weights, the spacing between neighbouring points along the surface, and the
//! box that holds the shape. The force system, the interpolation and the forces see
//! only these, so a second body shape is one more constructor beside
//! [`Body::flat_plate`].
//!
//! # The flat plate
//!
//! A zero-thickness rectangle of chord `c` and span `b` (any aspect ratio `b / c`).
//! Geometry (plate frame, dimensionless by the chord):
//! * the leading edge is the segment `x = y = 0`, `z in [-span/2, span/2]` (the plate is
//!   centred at the origin in span) when `leading_edge = [0, 0, 0]`;
//! * the plate is pitched by the angle of attack `alpha` about its leading edge in the
//!   x-y plane: the chord direction is `(cos alpha, -sin alpha, 0)`, so the trailing
//!   edge sits below the leading edge and, for a free stream along `+x`, a positive
//!   `alpha` gives a positive lift along `+y`;
//! * the span direction is `+z`.
//!
//! The plate therefore occupies `x in [0, c cos alpha]`, `y in [-c sin alpha, 0]`,
//! `z in [-b/2, b/2]`; the uniform box of the grid must hold this region plus the
//! support of the delta kernel on every side ([`crate::ib`] checks it).
//!
//! Lagrangian points: `n_c = round(c / h) + 1` along the chord and `n_s = round(b / h) + 1`
//! along the span, equally spaced with points on the edges (26 x 51 at `h = 0.04`).
//! Point `l = i + n_c * j` (chord index `i` fastest) sits at
//! `leading_edge + (i / (n_c - 1)) c e_chord + (-b/2 + j b / (n_s - 1)) e_z`.
//! Its surface weight `dA_l` is the tensor-product trapezoid rule (halved on an edge,
//! quartered at a corner), so `sum_l dA_l = c b` exactly.

/// Parameters of the flat plate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlateParams {
    /// Chord length `c` (1 in the study).
    pub chord: f64,
    /// Span `b` (2 in the study: aspect ratio 2).
    pub span: f64,
    /// Angle of attack in radians.
    pub alpha: f64,
    /// Position of the leading edge's mid-span point.
    pub leading_edge: [f64; 3],
}

impl Default for PlateParams {
    /// The study's plate: chord 1, span 2, 25 degrees, leading edge at the origin.
    fn default() -> Self {
        PlateParams {
            chord: 1.0,
            span: 2.0,
            alpha: 25f64.to_radians(),
            leading_edge: [0.0; 3],
        }
    }
}

impl PlateParams {
    /// The study's plate at `alpha_deg` degrees.
    pub fn with_alpha_deg(alpha_deg: f64) -> Self {
        PlateParams {
            alpha: alpha_deg.to_radians(),
            ..Default::default()
        }
    }
    /// The same plate moved so that its mid-chord, mid-span point is at the origin.
    pub fn centred(self) -> Self {
        let e = self.chord_dir();
        let le = [-0.5 * self.chord * e[0], -0.5 * self.chord * e[1], 0.0];
        PlateParams {
            leading_edge: le,
            ..self
        }
    }
    /// Unit vector along the chord, from leading to trailing edge.
    pub fn chord_dir(&self) -> [f64; 3] {
        [self.alpha.cos(), -self.alpha.sin(), 0.0]
    }
    /// Unit normal `e_z x e_chord = (sin alpha, cos alpha, 0)` (the suction side for
    /// `0 < alpha < 90 deg`).
    pub fn normal(&self) -> [f64; 3] {
        [self.alpha.sin(), self.alpha.cos(), 0.0]
    }
    /// Axis-aligned bounding box `(lo, hi)` of the plate.
    pub fn bounding_box(&self) -> ([f64; 3], [f64; 3]) {
        let e = self.chord_dir();
        let le = self.leading_edge;
        let te = [le[0] + self.chord * e[0], le[1] + self.chord * e[1], le[2]];
        let lo = [le[0].min(te[0]), le[1].min(te[1]), le[2] - 0.5 * self.span];
        let hi = [le[0].max(te[0]), le[1].max(te[1]), le[2] + 0.5 * self.span];
        (lo, hi)
    }
}

/// Errors in building a body.
#[derive(Clone, Debug, PartialEq)]
pub enum BodyError {
    /// A parameter is not finite or not positive where it must be.
    InvalidParameter { name: &'static str, value: f64 },
    /// The point spacing asked for gives fewer than two points along a direction.
    TooCoarse { h: f64 },
}

impl std::fmt::Display for BodyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BodyError::InvalidParameter { name, value } => {
                write!(f, "invalid plate parameter {name} = {value}")
            }
            BodyError::TooCoarse { h } => {
                write!(
                    f,
                    "point spacing h = {h} leaves fewer than two points across the plate"
                )
            }
        }
    }
}

impl std::error::Error for BodyError {}

/// A body sampled by Lagrangian points with surface weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// Point positions.
    pub points: Vec<[f64; 3]>,
    /// Surface weight `dA_l` of each point (sums to the body's area).
    pub area_weights: Vec<f64>,
    /// Point spacing asked for (the nominal grid spacing `h`).
    pub h: f64,
    /// Distance between neighbouring points along each direction of the surface (the
    /// interpolation checks them against the grid spacing).
    pub spacings: Vec<f64>,
    /// Axis-aligned box `(lo, hi)` holding the shape.
    pub bounds: ([f64; 3], [f64; 3]),
    /// The points as a lattice `[rows, columns]` (for the plate `[span, chord]`: point
    /// `j * columns + i` is chord station `i` of span station `j`).
    pub lattice: [usize; 2],
}

impl Body {
    /// Samples `plate` with points at spacing close to `h` (see the module documentation).
    pub fn flat_plate(plate: &PlateParams, h: f64) -> Result<Body, BodyError> {
        for (name, v) in [("chord", plate.chord), ("span", plate.span), ("h", h)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(BodyError::InvalidParameter { name, value: v });
            }
        }
        if !plate.alpha.is_finite() {
            return Err(BodyError::InvalidParameter {
                name: "alpha",
                value: plate.alpha,
            });
        }
        if plate.leading_edge.iter().any(|v| !v.is_finite()) {
            return Err(BodyError::InvalidParameter {
                name: "leading_edge",
                value: f64::NAN,
            });
        }
        let nc = (plate.chord / h).round() as usize + 1;
        let ns = (plate.span / h).round() as usize + 1;
        if nc < 2 || ns < 2 {
            return Err(BodyError::TooCoarse { h });
        }
        let e = plate.chord_dir();
        let dc = plate.chord / (nc - 1) as f64;
        let ds = plate.span / (ns - 1) as f64;
        let mut points = Vec::with_capacity(nc * ns);
        let mut area_weights = Vec::with_capacity(nc * ns);
        for j in 0..ns {
            let z = -0.5 * plate.span + j as f64 * ds;
            let wz = if j == 0 || j == ns - 1 { 0.5 * ds } else { ds };
            for i in 0..nc {
                let sc = i as f64 * dc;
                let wc = if i == 0 || i == nc - 1 { 0.5 * dc } else { dc };
                let le = plate.leading_edge;
                points.push([le[0] + sc * e[0], le[1] + sc * e[1], le[2] + z]);
                area_weights.push(wc * wz);
            }
        }
        Ok(Body {
            points,
            area_weights,
            h,
            spacings: vec![dc, ds],
            bounds: plate.bounding_box(),
            lattice: [ns, nc],
        })
    }

    /// Number of Lagrangian points.
    pub fn n_points(&self) -> usize {
        self.points.len()
    }

    /// Sum of the surface weights (the body's area).
    pub fn area(&self) -> f64 {
        self.area_weights.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn study_plate_at_h004_has_26_by_51_points_and_area_2() {
        let b = Body::flat_plate(&PlateParams::default(), 0.04).unwrap();
        assert_eq!(b.n_points(), 26 * 51);
        assert!((b.area() - 2.0).abs() < 1e-13);
        let (dc, ds) = (b.spacings[0], b.spacings[1]);
        assert!((dc - 0.04).abs() < 1e-15 && (ds - 0.04).abs() < 1e-15);
        // Leading edge at x = y = 0, trailing edge at (cos a, -sin a).
        let a = 25f64.to_radians();
        let te = b.points[25];
        assert!((te[0] - a.cos()).abs() < 1e-14 && (te[1] + a.sin()).abs() < 1e-14);
        assert!((b.points[0][2] + 1.0).abs() < 1e-15);
        assert!((b.points.last().unwrap()[2] - 1.0).abs() < 1e-15);
        for p in &b.points {
            assert!(p[0] >= -1e-15 && p[1] <= 1e-15);
        }
    }

    #[test]
    fn centred_plate_has_its_mid_chord_at_the_origin() {
        let p = PlateParams::with_alpha_deg(30.0).centred();
        let (lo, hi) = p.bounding_box();
        for d in 0..3 {
            assert!((lo[d] + hi[d]).abs() < 1e-15, "axis {d}: {lo:?} {hi:?}");
        }
        let b = Body::flat_plate(&p, 0.1).unwrap();
        let (nc, ns) = (11, 21); // chord 1 and span 2 at h = 0.1
        assert_eq!(b.n_points(), nc * ns);
        let mid = b.points[nc / 2 + nc * (ns / 2)];
        assert!(mid.iter().all(|v| v.abs() < 1e-15), "{mid:?}");
    }

    #[test]
    fn a_plate_of_another_aspect_ratio_has_its_area_and_bounds() {
        let p = PlateParams {
            span: 0.5,
            ..PlateParams::with_alpha_deg(10.0)
        };
        let b = Body::flat_plate(&p, 0.05).unwrap();
        assert_eq!(b.n_points(), 21 * 11);
        assert!((b.area() - 0.5).abs() < 1e-14);
        let (lo, hi) = b.bounds;
        for x in &b.points {
            for d in 0..3 {
                assert!(x[d] >= lo[d] - 1e-15 && x[d] <= hi[d] + 1e-15);
            }
        }
        assert_eq!((lo[2], hi[2]), (-0.25, 0.25));
    }

    #[test]
    fn bad_parameters_are_errors() {
        assert!(Body::flat_plate(&PlateParams::default(), 0.0).is_err());
        assert!(Body::flat_plate(&PlateParams::default(), 5.0).is_err());
        let p = PlateParams {
            chord: f64::NAN,
            ..Default::default()
        };
        assert!(Body::flat_plate(&p, 0.04).is_err());
    }
}
