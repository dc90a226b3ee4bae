//! An axis direction fused over frames, with what else is known about it.
//!
//! Each view's image axis line back-projects to a plane through that camera's centre
//! which contains the 3D axis: one linear constraint `n · a = 0` per view, with the
//! plane normal's angular uncertainty σ. Two views fix `a` unless the planes are
//! nearly parallel (the axis near an epipolar plane: an object lying along the
//! baseline). The constraints are accumulated as an information matrix
//! `M = Σ n nᵀ / σ²` (in world coordinates, so a head that re-aims adds new planes to
//! the same sum), with exponential forgetting so an object that moves is followed. The
//! axis is the eigenvector of `M`'s smallest eigenvalue λ₁; perturbing it by δ along
//! the other eigenvectors costs `(λᵢ − λ₁) δ²`, so its standard deviation in the worst
//! direction is `1 / √(λ₂ − λ₁)`.
//!
//! A support plane adds what the views cannot give. An object whose planes are
//! consistent with an axis in the support plane (the χ² increase of that constrained
//! fit below `gate_chi2`) and whose centre is low enough to lie on it is taken as lying:
//! `n_s nᵀ_s / σ_s²` is added, and with either view's plane the axis is fixed even
//! along the baseline. One whose planes are consistent with the support normal, within
//! `upright_snap`, is taken as standing on it. A frame whose planes contradict the
//! fused axis by more than `reset_chi2` restarts the fusion (the object was moved).
//! The tests are per frame and the fused certainty is capped ([`MAX_GAIN`]): most of a
//! frame's error is the object's shape (caps, shading), which repeats from frame to
//! frame, so summing frames as if independent would claim what is not known.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};

/// One view's constraint: the back-projected plane of its image axis line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneObservation {
    pub normal: Unit<Vector3<f64>>,
    /// Angular standard deviation of the normal (rad).
    pub std: f64,
}

/// The surface the object may rest on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupportPrior {
    pub point: Point3<f64>,
    /// Unit, up.
    pub normal: Unit<Vector3<f64>>,
    /// How flat and well known it is (rad): the prior's weight.
    pub std: f64,
    /// A lying object's centre is at most this high above the support (m).
    pub lying_max_height: f64,
    /// An axis consistent with the normal and within this of it (rad) stands on it.
    pub upright_snap: f64,
}

/// The fused standard deviation is at least the single frame's / √MAX_GAIN.
pub const MAX_GAIN: f64 = 4.0;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionConfig {
    /// Forgetting time constant in frames (sequence numbers, not clock time, so a
    /// replay reconstructs exactly as the run did); 0 = each frame alone.
    pub memory_frames: u64,
    /// χ² (1 dof) below which a constrained fit is accepted.
    pub gate_chi2: f64,
    /// χ² of a new frame against the fused axis above which the fusion restarts.
    pub reset_chi2: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Constraint {
    None,
    Lying,
    Upright,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedAxis {
    /// Unit, sign: `axis · sign_reference ≥ 0`.
    pub axis: Unit<Vector3<f64>>,
    /// Standard deviation in the worst direction (rad); infinite when unmeasured.
    pub std: f64,
    pub constraint: Constraint,
    /// Effective number of frames in the fusion.
    pub frames: f64,
}

#[derive(Debug, Clone, Default)]
pub struct AxisFilter {
    info: Matrix3<f64>,
    frames: f64,
    last_seq: Option<u64>,
}

/// Smallest eigenpair and the gap to the next: (vector, λ₁, λ₂ − λ₁).
fn smallest(m: &Matrix3<f64>) -> (Vector3<f64>, f64, f64) {
    let e = SymmetricEigen::new(*m);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    let v = e.eigenvectors.column(idx[0]).into_owned();
    let l1 = e.eigenvalues[idx[0]];
    (v, l1, e.eigenvalues[idx[1]] - l1)
}

fn add(m: &mut Matrix3<f64>, n: &Vector3<f64>, w: f64) {
    *m += n * n.transpose() * w;
}

/// `M`'s smallest eigenpair within the plane ⊥ `normal`: (vector, value).
fn smallest_in_plane(m: &Matrix3<f64>, normal: &Vector3<f64>) -> (Vector3<f64>, f64) {
    let u = normal
        .cross(&Vector3::x())
        .try_normalize(1e-6)
        .unwrap_or_else(|| normal.cross(&Vector3::y()).normalize());
    let v = normal.cross(&u);
    let (a, b, c) = (u.dot(&(m * u)), u.dot(&(m * v)), v.dot(&(m * v)));
    // Smallest eigenvalue of [[a, b], [b, c]] and its vector.
    let mean = 0.5 * (a + c);
    let d = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let l = mean - d;
    let (x, y) = if b.abs() > 1e-300 {
        (l - c, b)
    } else if a <= c {
        (1.0, 0.0)
    } else {
        (0.0, 1.0)
    };
    let dir = (u * x + v * y).try_normalize(1e-300).unwrap_or(u);
    (dir, l)
}

impl AxisFilter {
    pub fn new() -> AxisFilter {
        AxisFilter::default()
    }

    /// Forgets everything (the target was lost).
    pub fn reset(&mut self) {
        *self = AxisFilter::default();
    }

    /// Adds the planes of frame `seq`, with the object's centre `centre` (for the
    /// support test) and returns the fused axis; `None` when nothing is measured yet.
    pub fn update(
        &mut self,
        seq: u64,
        planes: &[PlaneObservation],
        centre: &Point3<f64>,
        support: Option<&SupportPrior>,
        cfg: &FusionConfig,
        sign_reference: &Vector3<f64>,
    ) -> Option<FusedAxis> {
        let mut frame = Matrix3::zeros();
        let mut used = 0;
        for p in planes.iter().filter(|p| p.std > 0.0 && p.std.is_finite()) {
            add(&mut frame, &p.normal, 1.0 / (p.std * p.std));
            used += 1;
        }
        // A frame with no usable plane adds nothing, not even a frame to the count.
        if used == 0 {
            return None;
        }
        // A source that numbers again from below (a restarted camera) starts afresh.
        let decay = match (self.last_seq, cfg.memory_frames) {
            (_, 0) | (None, _) => 0.0,
            (Some(last), _) if seq <= last => 0.0,
            (Some(last), tau) => (-((seq - last) as f64) / tau as f64).exp(),
        };
        // A frame that contradicts the fused axis restarts the fusion.
        if decay > 0.0 && self.frames > 0.0 {
            let (a, _, _) = smallest(&self.info);
            if a.dot(&(frame * a)) > cfg.reset_chi2 {
                self.frames = 0.0;
                self.info = Matrix3::zeros();
            }
        }
        self.info = self.info * decay + frame;
        self.frames = self.frames * decay + 1.0;
        self.last_seq = Some(seq);
        let m = self.info;
        if !m.iter().all(|x| x.is_finite()) || m.norm() == 0.0 {
            self.reset();
            return None;
        }
        let (mut axis, l1, _) = smallest(&m);
        let mut total = m;
        let mut constraint = Constraint::None;
        if let Some(s) = support {
            let n = s.normal.into_inner();
            let w = 1.0 / (s.std * s.std);
            let low = s.normal.dot(&(centre - s.point)) <= s.lying_max_height;
            let (_, l_in) = smallest_in_plane(&m, &n);
            let upright_chi2 = n.dot(&(m * n)) - l1;
            let near_normal = axis.dot(&n).abs().min(1.0).acos() <= s.upright_snap;
            // Per frame: the frames' errors are mostly the shape's (correlated), not
            // noise, so a sum over frames would reject every real object in time.
            let frames = self.frames.max(1.0);
            if low && (l_in - l1) / frames <= cfg.gate_chi2 {
                add(&mut total, &n, w);
                constraint = Constraint::Lying;
            } else if near_normal && upright_chi2 / frames <= cfg.gate_chi2 {
                total += (Matrix3::identity() - n * n.transpose()) * w;
                constraint = Constraint::Upright;
            }
            if constraint != Constraint::None {
                axis = smallest(&total).0;
            }
        }
        // For the same reason the fusion may not claim more than `MAX_GAIN` frames'
        // worth of certainty.
        let (_, _, gap) = smallest(&total);
        let gain = self.frames.min(MAX_GAIN) / self.frames.max(1.0);
        let std = if gap > 0.0 {
            1.0 / (gap * gain).sqrt()
        } else {
            f64::INFINITY
        };
        if axis.dot(sign_reference) < 0.0 {
            axis = -axis;
        }
        Some(FusedAxis {
            axis: Unit::new_normalize(axis),
            std,
            constraint,
            frames: self.frames,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn plane_through(
        camera: Point3<f64>,
        centre: Point3<f64>,
        axis: Vector3<f64>,
        noise: f64,
    ) -> PlaneObservation {
        let n = (centre - camera).cross(&axis).normalize();
        // Tilt the normal by `noise` about the axis (an image line angle error).
        let r = nalgebra::Rotation3::from_axis_angle(&Unit::new_normalize(centre - camera), noise);
        PlaneObservation {
            normal: Unit::new_normalize(r * n),
            std: 0.3f64.to_radians(),
        }
    }

    fn support() -> SupportPrior {
        SupportPrior {
            point: Point3::new(0.0, 0.0, -0.35),
            normal: Vector3::z_axis(),
            std: 0.3f64.to_radians(),
            lying_max_height: 0.05,
            upright_snap: 3f64.to_radians(),
        }
    }

    const CFG: FusionConfig = FusionConfig {
        memory_frames: 15,
        gate_chi2: 9.0,
        reset_chi2: 25.0,
    };

    fn cams() -> [Point3<f64>; 2] {
        [
            Point3::new(-0.16, 0.04, 0.03),
            Point3::new(0.16, 0.04, 0.03),
        ]
    }

    #[test]
    fn an_object_lying_along_the_baseline_is_fixed_by_the_support() {
        let centre = Point3::new(0.0, 1.3, -0.33);
        let truth = Vector3::x();
        let mut f = AxisFilter::new();
        let mut free = AxisFilter::new();
        let mut out = None;
        let mut unconstrained = None;
        for k in 0..10u64 {
            let noise = if k % 2 == 0 { 0.2f64 } else { -0.2 }.to_radians();
            let planes = cams().map(|c| plane_through(c, centre, truth, noise));
            out = f.update(k, &planes, &centre, Some(&support()), &CFG, &Vector3::x());
            unconstrained = free.update(k, &planes, &centre, None, &CFG, &Vector3::x());
        }
        let out = out.unwrap();
        assert_eq!(out.constraint, Constraint::Lying);
        let err = out.axis.dot(&truth).abs().min(1.0).acos().to_degrees();
        assert!(err < 1.0, "{err} deg");
        assert!(out.std.to_degrees() < 2.0, "{}", out.std.to_degrees());
        // Without the support, the same planes leave the axis unmeasured: a large std.
        let u = unconstrained.unwrap();
        assert!(u.std.to_degrees() > 10.0, "{}", u.std.to_degrees());
    }

    #[test]
    fn a_standing_axis_snaps_to_the_normal_and_a_leaning_one_does_not() {
        let mut f = AxisFilter::new();
        let centre = Point3::new(0.0, 1.3, -0.28);
        let planes = cams().map(|c| plane_through(c, centre, Vector3::z(), 0.0));
        let o = f
            .update(0, &planes, &centre, Some(&support()), &CFG, &Vector3::z())
            .unwrap();
        assert_eq!(o.constraint, Constraint::Upright);
        assert!(o.axis.dot(&Vector3::z()) > 1.0 - 1e-9);
        let lean = Vector3::new(0.5, 0.0, 0.866).normalize();
        let mut f = AxisFilter::new();
        let planes = cams().map(|c| plane_through(c, centre, lean, 0.0));
        let o = f
            .update(0, &planes, &centre, Some(&support()), &CFG, &Vector3::z())
            .unwrap();
        assert_eq!(o.constraint, Constraint::None);
        assert!(o.axis.dot(&lean) > 1.0 - 1e-9);
    }

    #[test]
    fn a_moved_object_restarts_the_fusion() {
        let mut f = AxisFilter::new();
        let centre = Point3::new(0.0, 1.3, -0.2);
        let a = Vector3::new(0.0, 0.5, 0.866).normalize();
        let b = Vector3::new(0.5, 0.0, 0.866).normalize();
        for k in 0..5u64 {
            let planes = cams().map(|c| plane_through(c, centre, a, 0.0));
            f.update(k, &planes, &centre, None, &CFG, &Vector3::z());
        }
        let planes = cams().map(|c| plane_through(c, centre, b, 0.0));
        let o = f
            .update(6, &planes, &centre, None, &CFG, &Vector3::z())
            .unwrap();
        assert!(o.axis.dot(&b) > 1.0 - 1e-9);
        assert_eq!(o.frames, 1.0);
    }
}
