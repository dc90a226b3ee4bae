//! The reconstructor stage as one value: tracks in (from the four track topics), the
//! pairing's clock ticks, and the poses solved from what is complete. `sg-reconstructor`
//! and the one-process baseline of `grasp bench pipeline` both run this; the caller
//! reads the bus and the clock and publishes.

use super::pairing::Paired;
use super::{Config, Target};
use messages::{EllipseTrack, Pose3d, Stage, TargetId, TrackStatus};
use nalgebra::Vector2;
use std::time::Duration;

pub struct ReconstructStage {
    cfg: Config,
    targets: [Target; 2],
    /// What the pairing completed since the last solve, per target (0 object, 1 hand).
    out: [Vec<Paired>; 2],
    /// The hand's latest tracked blob per camera (left, right): where it may hide the
    /// object. Kept through the hand tracker's losses up to [`LOST_HAND_MEMORY_NS`]:
    /// a hand the tracker lost over the object (at a gaze saccade its window is left
    /// behind) is still there, and the object's blob it cuts is no full view.
    hand: [Option<EllipseTrack>; 2],
}

impl ReconstructStage {
    pub fn new(cfg: Config) -> ReconstructStage {
        ReconstructStage {
            cfg,
            targets: [Target::new(TargetId::Object), Target::new(TargetId::Hand)],
            out: [Vec::new(), Vec::new()],
            hand: [None, None],
        }
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// How often the caller ticks ([`ReconstructStage::on_tick`]): half the pairing's
    /// timeout, so a side is reported missing at most 1.5 timeouts after its partner.
    pub fn tick_period(&self) -> Duration {
        Duration::from_nanos(self.cfg.timeout_ns / 2)
    }

    /// A track read at `now_ns` from input `i`, in the order of the track topics:
    /// 0 left/object, 1 right/object, 2 left/hand, 3 right/hand.
    pub fn on_track(&mut self, i: usize, t: EllipseTrack, now_ns: u64) {
        let k = (i / 2).min(1);
        if k == 1 {
            let kept = &mut self.hand[i % 2];
            if t.status == TrackStatus::Tracked.code() {
                *kept = Some(t);
            } else if kept.is_some_and(|h| {
                t.stamp.capture_ns.saturating_sub(h.stamp.capture_ns) > LOST_HAND_MEMORY_NS
            }) {
                *kept = None;
            }
        }
        self.targets[k]
            .pairer
            .push(t, i.is_multiple_of(2), now_ns, &mut self.out[k]);
    }

    /// The periodic tick at `now_ns`: sides overdue by the timeout are reported
    /// missing (`u64::MAX`: every side still waiting, at the end of a stream).
    pub fn on_tick(&mut self, now_ns: u64) {
        for (k, t) in self.targets.iter_mut().enumerate() {
            t.pairer
                .expire(now_ns, self.cfg.timeout_ns, &mut self.out[k]);
        }
    }

    /// Solves what is complete, the object's poses first, then the hand's, handing each
    /// to `emit(target, pose)` as it is solved. `clock` is read as each solve starts (a
    /// whole pair's input time: a side missing has none, its wait for the partner is
    /// neither transport nor work) and as it ends (the publish time).
    pub fn solve(&mut self, clock: &mut impl FnMut() -> u64, mut emit: impl FnMut(usize, Pose3d)) {
        for k in 0..2 {
            for p in self.out[k].drain(..) {
                let both = matches!(p, Paired::Both(..));
                let started_ns = clock();
                let hidden = if k == 0 { hidden_by(&p, &self.hand) } else { 0 };
                let mut pose = self.targets[k].solve_hidden(&self.cfg, p, hidden);
                if both {
                    pose.stages.set_received(Stage::Reconstructor, started_ns);
                }
                pose.stages.set(Stage::Reconstructor, clock());
                emit(k, pose);
            }
        }
    }
}

/// The images (bit 0 left, bit 1 right) where the hand's blob overlaps the object's:
/// their boxes (OpenCV's, 4σ wide: a little larger than the blobs) within
/// [`HIDE_MARGIN_PX`].
fn hidden_by(p: &Paired, hand: &[Option<EllipseTrack>; 2]) -> u32 {
    let Paired::Both(l, r) = p else { return 0 };
    let mut bits = 0;
    for (c, (o, h)) in [(l, &hand[0]), (r, &hand[1])].into_iter().enumerate() {
        if let Some(h) = h
            && o.status == TrackStatus::Tracked.code()
            && boxes_overlap(o, h, HIDE_MARGIN_PX)
        {
            bits |= 1 << c;
        }
    }
    bits
}

/// How long a lost hand is taken to be where it was last tracked (ns). The hand's
/// tracker finds it again within a frame or two when it is there (seed 11 scene 29 of
/// the whole-space eval lost it for one frame over the object, at a gaze saccade; that
/// frame counted as a full view, and its pose, 17 cm off, was what the object was held
/// at to the end).
pub const LOST_HAND_MEMORY_NS: u64 = 500_000_000;

/// Boxes closer than this count as overlapping (px).
const HIDE_MARGIN_PX: f64 = 2.0;

/// Whether two tracks' rotated boxes, each grown by `margin`, overlap (separating axes:
/// each box's two edge directions).
fn boxes_overlap(a: &EllipseTrack, b: &EllipseTrack, margin: f64) -> bool {
    // Centre and the two half-extent vectors (to a major and a minor end).
    let half = |t: &EllipseTrack| {
        let c = Vector2::from(t.center);
        let u = Vector2::from(t.p1) - c;
        let v = Vector2::from(t.q1) - c;
        (c, u, v)
    };
    let (ca, ua, va) = half(a);
    let (cb, ub, vb) = half(b);
    let d = cb - ca;
    for axis in [ua, va, ub, vb] {
        let Some(n) = axis.try_normalize(1e-9) else {
            continue;
        };
        let ra = ua.dot(&n).abs() + va.dot(&n).abs() + margin;
        let rb = ub.dot(&n).abs() + vb.dot(&n).abs() + margin;
        if d.dot(&n).abs() > ra + rb {
            return false;
        }
    }
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use messages::{CameraId, PoseStatus, Stamp};

    trait WithCamera {
        fn with_camera(self, c: CameraId) -> Self;
    }

    impl WithCamera for EllipseTrack {
        fn with_camera(mut self, c: CameraId) -> Self {
            self.camera = c as u32;
            self.target = TargetId::Object as u32;
            self
        }
    }

    const MS: u64 = 1_000_000;

    fn stage() -> ReconstructStage {
        ReconstructStage::new(
            Config::parse(
                include_str!("../../../../config/reconstructor.toml"),
                std::path::Path::new("config/reconstructor.toml"),
            )
            .unwrap(),
        )
    }

    fn track(camera: CameraId, target: TargetId, seq: u64) -> EllipseTrack {
        EllipseTrack {
            stamp: Stamp {
                seq,
                capture_ns: seq * 33 * MS,
            },
            camera: camera as u32,
            target: target as u32,
            ..EllipseTrack::default()
        }
    }

    fn solved(s: &mut ReconstructStage) -> Vec<(usize, u32, u64)> {
        let mut t = 0;
        let mut clock = || {
            t += 1;
            t
        };
        let mut v = Vec::new();
        s.solve(&mut clock, |k, p| v.push((k, p.status, p.stamp.seq)));
        v
    }

    #[test]
    fn a_late_side_pairs_until_the_tick_gives_up_on_it() {
        let mut s = stage();
        let timeout = s.config().timeout_ns;
        s.on_track(0, track(CameraId::Left, TargetId::Object, 1), 0);
        // Past the timeout, but no tick yet: the right side still pairs.
        s.on_track(1, track(CameraId::Right, TargetId::Object, 1), 2 * timeout);
        let v = solved(&mut s);
        assert_eq!(v.len(), 1);
        assert_ne!(v[0].1, PoseStatus::MissingRight.code());
        // A left side whose right never comes: reported missing by the tick only.
        s.on_track(0, track(CameraId::Left, TargetId::Object, 2), 3 * timeout);
        assert!(solved(&mut s).is_empty());
        s.on_tick(3 * timeout + timeout / 2);
        assert!(solved(&mut s).is_empty(), "not overdue yet");
        s.on_tick(4 * timeout + 1);
        assert_eq!(
            solved(&mut s),
            vec![(0, PoseStatus::MissingRight.code(), 2)]
        );
    }

    #[test]
    fn the_object_comes_first_and_only_a_whole_pair_has_an_input_time() {
        let mut s = stage();
        s.on_track(2, track(CameraId::Left, TargetId::Hand, 1), 0);
        s.on_track(3, track(CameraId::Right, TargetId::Hand, 1), 0);
        s.on_track(0, track(CameraId::Left, TargetId::Object, 1), 0);
        s.on_tick(u64::MAX);
        let mut t = 10;
        let mut clock = || {
            t += 1;
            t
        };
        let mut got = Vec::new();
        s.solve(&mut clock, |k, p| got.push((k, p)));
        assert_eq!(got.iter().map(|(k, _)| *k).collect::<Vec<_>>(), [0, 1]);
        let (obj, hand) = (&got[0].1, &got[1].1);
        assert_eq!(obj.status, PoseStatus::MissingRight.code());
        assert_eq!(obj.stages.received(Stage::Reconstructor), None);
        assert_eq!(hand.stages.received(Stage::Reconstructor), Some(13));
        assert_eq!(hand.stages.get(Stage::Reconstructor), Some(14));
    }

    /// A tracked blob's box: centre, major half-extent along `angle_deg`, minor half.
    fn blob(c: [f64; 2], major: f64, minor: f64, angle_deg: f64) -> EllipseTrack {
        let (s, co) = angle_deg.to_radians().sin_cos();
        EllipseTrack {
            status: TrackStatus::Tracked.code(),
            center: c,
            p1: [c[0] + major * co, c[1] + major * s],
            q1: [c[0] - minor * s, c[1] + minor * co],
            ..EllipseTrack::default()
        }
    }

    #[test]
    fn turned_boxes_overlap_only_where_they_do() {
        let a = blob([100.0, 100.0], 30.0, 8.0, 0.0);
        // Beside it along the major axis, 3 px clear (more than the margin), then
        // touching.
        assert!(!boxes_overlap(
            &a,
            &blob([100.0 + 30.0 + 3.0 + 2.0 + 3.0, 100.0], 3.0, 3.0, 0.0),
            2.0
        ));
        assert!(boxes_overlap(
            &a,
            &blob([100.0 + 30.0 + 3.0 + 1.0, 100.0], 3.0, 3.0, 0.0),
            2.0
        ));
        // Diagonal to a corner of a turned box: clear of the box though inside its
        // bounding circle.
        let b = blob([100.0, 100.0], 30.0, 4.0, 45.0);
        assert!(!boxes_overlap(
            &b,
            &blob([100.0 + 15.0, 100.0 - 15.0], 5.0, 5.0, 0.0),
            2.0
        ));
        assert!(boxes_overlap(
            &b,
            &blob([100.0 + 15.0, 100.0 + 15.0], 5.0, 5.0, 0.0),
            2.0
        ));
    }

    #[test]
    fn an_object_the_hand_overlaps_keeps_its_last_full_view_pose() {
        let mut s = stage();
        let seen = Pose3d {
            status: PoseStatus::Valid.code(),
            position: [0.1, 1.2, -0.3],
            axis: [1.0, 0.0, 0.0],
            ..Pose3d::default()
        };
        s.targets[0].last_seen = Some(seen);
        let obj = |camera, seq| {
            EllipseTrack {
                stamp: Stamp {
                    seq,
                    capture_ns: seq,
                },
                ..blob([320.0, 240.0], 30.0, 8.0, 10.0)
            }
            .with_camera(camera)
        };
        // The hand's blob over the object's in the right image only.
        s.on_track(
            2,
            EllipseTrack {
                ..blob([100.0, 100.0], 20.0, 6.0, 90.0)
            },
            0,
        );
        s.on_track(
            3,
            EllipseTrack {
                ..blob([330.0, 250.0], 20.0, 6.0, 90.0)
            },
            0,
        );
        s.on_track(0, obj(CameraId::Left, 7), 0);
        s.on_track(1, obj(CameraId::Right, 7), 0);
        let mut got = Vec::new();
        s.solve(&mut || 0, |k, p| got.push((k, p)));
        let (k, p) = got[0];
        assert_eq!(k, 0);
        assert_eq!(p.hidden, 0b10);
        assert_eq!(p.stamp.seq, 7);
        assert_eq!((p.position, p.axis), (seen.position, seen.axis));
        // Held no longer than MAX_HOLD_NS: past it the frame is measured again, and a
        // frame measured while overlapped is not kept as a full view.
        let late = super::super::MAX_HOLD_NS + 1;
        s.on_track(0, obj(CameraId::Left, late), 0);
        s.on_track(1, obj(CameraId::Right, late), 0);
        let mut got = Vec::new();
        s.solve(&mut || 0, |k, p| got.push((k, p)));
        assert_ne!(got[0].1.position, seen.position);
        assert_eq!(s.targets[0].last_seen, Some(seen));
    }

    #[test]
    fn a_hand_lost_over_the_object_still_hides_it_for_a_while() {
        let mut s = stage();
        let at = |t: EllipseTrack, ns: u64| EllipseTrack {
            stamp: Stamp {
                seq: ns / MS,
                capture_ns: ns,
            },
            ..t
        };
        let obj = |camera, ns| at(blob([320.0, 240.0], 30.0, 8.0, 10.0), ns).with_camera(camera);
        let lost = |ns| {
            at(
                EllipseTrack {
                    status: TrackStatus::Lost.code(),
                    ..EllipseTrack::default()
                },
                ns,
            )
        };
        let frame = |s: &mut ReconstructStage, ns: u64| {
            s.on_track(0, obj(CameraId::Left, ns), 0);
            s.on_track(1, obj(CameraId::Right, ns), 0);
            let mut got = Vec::new();
            s.solve(&mut || 0, |k, p| got.push((k, p)));
            got.iter().find(|(k, _)| *k == 0).map(|(_, p)| p.hidden)
        };
        s.targets[0].last_seen = Some(Pose3d {
            status: PoseStatus::Valid.code(),
            position: [0.1, 1.2, -0.3],
            ..Pose3d::default()
        });
        // Tracked over the object in the right image, then lost there.
        s.on_track(3, at(blob([330.0, 250.0], 20.0, 6.0, 90.0), 0), 0);
        assert_eq!(frame(&mut s, 0), Some(0b10));
        s.on_track(3, lost(100 * MS), 0);
        assert_eq!(
            frame(&mut s, 100 * MS),
            Some(0b10),
            "lost a frame ago: still there"
        );
        s.on_track(3, lost(super::LOST_HAND_MEMORY_NS + MS), 0);
        assert_eq!(
            frame(&mut s, super::LOST_HAND_MEMORY_NS + MS),
            Some(0),
            "lost for longer than the memory: gone"
        );
    }

    /// The object's tracks of frame `seq` (capture at `seq` ms) seen through the
    /// stage's head at `joints`: a bar 14 cm long lying at 45 degrees to the baseline,
    /// its blob a thin box along its image.
    fn seen(s: &ReconstructStage, joints: [f64; 4], seq: u64, shift_px: f64) -> [EllipseTrack; 2] {
        let views = geometry::StereoViews::from_head(&s.cfg.head, &joints).unwrap();
        let (a, b) = (
            nalgebra::Point3::new(-0.05, 1.25, -0.33),
            nalgebra::Point3::new(0.05, 1.35, -0.33),
        );
        [
            (&views.left, CameraId::Left),
            (&views.right, CameraId::Right),
        ]
        .map(|(v, c)| {
            let (pa, pb) = (v.project(&a).unwrap(), v.project(&b).unwrap());
            let (pa, pb) = ([pa.x + shift_px, pa.y], [pb.x + shift_px, pb.y]);
            let m = [(pa[0] + pb[0]) / 2.0, (pa[1] + pb[1]) / 2.0];
            let len = ((pb[0] - pa[0]).powi(2) + (pb[1] - pa[1]).powi(2)).sqrt();
            let angle = (pb[1] - pa[1]).atan2(pb[0] - pa[0]).to_degrees();
            let mut t = blob(m, len / 2.0, 4.0, angle);
            t.centroid = m;
            t.axis_p1 = pb;
            t.axis_p2 = pa;
            t.size = [8.0, len];
            t.stamp = Stamp {
                seq,
                capture_ns: seq * MS,
            };
            t.head_joint_count = 4;
            t.head_joints[..4].copy_from_slice(&joints);
            t.with_camera(c)
        })
    }

    fn frame(s: &mut ReconstructStage, [l, r]: [EllipseTrack; 2]) -> Pose3d {
        s.on_track(0, l, 0);
        s.on_track(1, r, 0);
        let mut got = Vec::new();
        s.solve(&mut || 0, |k, p| got.push((k, p)));
        got.into_iter().find(|(k, _)| *k == 0).unwrap().1
    }

    #[test]
    fn a_frame_while_the_trackers_settle_after_a_head_move_is_published_but_neither_kept_nor_fused()
    {
        let mut s = stage();
        let fix = s
            .cfg
            .head
            .fixate(&nalgebra::Point3::new(0.0, 1.3, -0.33), &[0.0; 4])
            .unwrap();
        let j = fix.joints.as_slice();
        let still = [j[0], j[1], j[2], j[3]];
        let t = seen(&s, still, 1, 0.0);
        let first = frame(&mut s, t);
        assert_eq!(first.status, PoseStatus::Valid.code());
        let t = seen(&s, still, 2, 0.0);
        let kept = frame(&mut s, t);
        assert_eq!(s.targets[0].last_seen, Some(kept));
        // The head turns 3 degrees; the trackers' blobs lag it (here by 20 px in one
        // image): measured and published, but the full view stays the one before.
        let turned = [still[0] + 0.052, still[1], still[2] + 0.052, still[3]];
        let [l, _] = seen(&s, turned, 3, 0.0);
        let [_, mut r_lagging] = seen(&s, turned, 3, 20.0);
        // Half in its window, half out: the blob turned 30 degrees, too.
        let c = r_lagging.centroid;
        let turn = |p: [f64; 2]| {
            let (sn, cs) = 30f64.to_radians().sin_cos();
            let (x, y) = (p[0] - c[0], p[1] - c[1]);
            [c[0] + cs * x - sn * y, c[1] + sn * x + cs * y]
        };
        r_lagging.axis_p1 = turn(r_lagging.axis_p1);
        r_lagging.axis_p2 = turn(r_lagging.axis_p2);
        let after = frame(&mut s, [l, r_lagging]);
        assert_eq!(after.status, PoseStatus::Valid.code());
        assert!(
            (nalgebra::Vector3::from(after.position) - nalgebra::Vector3::from(kept.position))
                .norm()
                > 0.05,
            "the lagging blob's pose is off: {:?} against {:?}",
            after.position,
            kept.position
        );
        assert_eq!(s.targets[0].last_seen, Some(kept));
        // The next frame still settles; the one after it is a full view again, and the
        // lagging frame never entered the axis fusion's memory (its count went on).
        let t = seen(&s, turned, 4, 0.0);
        frame(&mut s, t);
        assert_eq!(s.targets[0].last_seen, Some(kept));
        let t = seen(&s, turned, 5, 0.0);
        let settled = frame(&mut s, t);
        assert_eq!(s.targets[0].last_seen, Some(settled));
        assert!(
            settled.fused_frames > kept.fused_frames,
            "fused {} frames after the move, {} before it",
            settled.fused_frames,
            kept.fused_frames
        );
    }
}
