//! How stereograsp messages are laid out in an MCAP recording (docs/recording-format.md).
//!
//! Two kinds of channel:
//! - **raw** (`message_encoding = "stereograsp-reprc"`), one per bus topic, named like
//!   the topic: each message is the exact `#[repr(C)]` bytes that crossed the bus, so a
//!   replay publishes what was recorded, bit for bit. Frame topics carry the 96-byte
//!   `FrameHeader` only; the pixels are in the image channel.
//! - **display** (`protobuf`, Foxglove schemas), which Foxglove and the Rerun viewer
//!   show: `foxglove.RawImage` per camera (`/camera/left/image`, …, metadata
//!   `stereograsp.frame_of` names the raw topic whose header pairs with it by sequence)
//!   and `foxglove.FrameTransforms` on `/tf` for poses (world → object, hand, tcp, and
//!   the simulator's object_true / hand_true).
//!
//! MCAP `log_time` is CLOCK_MONOTONIC at receive (the clock every stamp uses),
//! `publish_time` the message's own time field, `sequence` its own sequence number
//! (low 32 bits).

use anyhow::{Result, bail};
use foxglove::messages::{FrameTransform, FrameTransforms, Quaternion, RawImage, Vector3};
use messages::topics::{self, Kind};
use messages::{
    ArmPoseTarget, ArmState, ArmVelocityCommand, BridgeStatus, CalibPoint, EllipseTrack,
    FrameHeader, GraspSpec, GripperCommand, GroundTruth, HeadCommand, HeadState, Pose3d,
    PoseStatus, ServoStatus, SimToolPose, Stamp,
};

pub const RAW_ENCODING: &str = "stereograsp-reprc";

/// How a recording's chunks are compressed.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    Lz4,
    None,
}

impl Compression {
    pub fn mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        }
    }
}
pub const META_FRAME_OF: &str = "stereograsp.frame_of";
pub const TF_TOPIC: &str = "/tf";

/// A bus message type whose bytes may be recorded and read back: plain data
/// (`bytemuck::Pod`, whose derive in `messages` refuses padding and pointers at compile
/// time) that names its sequence number and its time.
pub trait Recordable: bytemuck::Pod + Default + std::fmt::Debug {
    fn seq(&self) -> u64;
    fn time_ns(&self) -> u64;
}

macro_rules! recordable {
    ($($t:ty => |$m:ident| ($seq:expr, $time:expr)),+ $(,)?) => {$(
        impl Recordable for $t {
            fn seq(&self) -> u64 { let $m = self; $seq }
            fn time_ns(&self) -> u64 { let $m = self; $time }
        }
    )+};
}

recordable!(
    FrameHeader => |m| (m.seq, m.capture_ns),
    EllipseTrack => |m| (m.stamp.seq, m.stamp.capture_ns),
    Pose3d => |m| (m.stamp.seq, m.stamp.capture_ns),
    ArmVelocityCommand => |m| (m.seq, m.stamp.capture_ns),
    ArmPoseTarget => |m| (m.seq, m.stamp.capture_ns),
    GripperCommand => |m| (m.seq, m.time_ns),
    ArmState => |m| (m.seq, m.time_ns),
    HeadCommand => |m| (m.seq, m.time_ns),
    HeadState => |m| (m.seq, m.time_ns),
    GroundTruth => |m| (m.seq, m.time_ns),
    SimToolPose => |m| (m.seq, m.time_ns),
    ServoStatus => |m| (m.seq, m.time_ns),
    CalibPoint => |m| (m.seq, m.time_ns),
    BridgeStatus => |m| (m.seq, m.time_ns),
    GraspSpec => |m| (m.seq, m.time_ns),
    Stamp => |m| (m.seq, m.capture_ns),
);

pub fn bytes_of<T: Recordable>(v: &T) -> &[u8] {
    bytemuck::bytes_of(v)
}

/// Refuses a file that is not MCAP before the reader sees it: the reader would call it
/// a damaged recording.
pub fn check_magic(buf: &[u8]) -> Result<()> {
    if !buf.starts_with(mcap::MAGIC) {
        bail!("not an MCAP file (it does not start with MCAP's magic bytes)");
    }
    Ok(())
}

/// Reads a recorded message back; the length must be exactly the type's.
pub fn read<T: Recordable>(bytes: &[u8], topic: &str) -> Result<T> {
    if bytes.len() != size_of::<T>() {
        bail!(
            "{topic}: recorded message has {} bytes, {} needs {}",
            bytes.len(),
            std::any::type_name::<T>(),
            size_of::<T>()
        );
    }
    // Unaligned: the buffer comes from a file.
    Ok(bytemuck::pod_read_unaligned(bytes))
}

/// The type name and size a raw channel's schema declares for a topic's kind.
pub fn raw_type(kind: Kind) -> (&'static str, usize) {
    kind.raw_type()
}

/// Schema text of a raw channel: what a reader needs to check it decodes the same layout.
pub fn raw_schema_text(kind: Kind) -> String {
    let (name, size) = raw_type(kind);
    format!(
        "type={name}\nsize={size}\nlayout=#[repr(C)] little-endian, as defined in shared/messages\n"
    )
}

/// Parses `size=` out of a raw schema.
pub fn raw_schema_size(data: &[u8]) -> Option<usize> {
    std::str::from_utf8(data)
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("size="))
        .and_then(|v| v.trim().parse().ok())
}

/// Topics a recording holds by default: everything of the pipeline, not the tools'.
pub fn default_topics() -> Vec<&'static topics::Topic> {
    topics::ALL
        .iter()
        .filter(|t| {
            t.kind != Kind::Stamp && t.name != topics::DEMO_FRAMES && t.name != topics::CONTROL
        })
        .collect()
}

/// `/camera/left/image` for `stereograsp/camera/left`.
pub fn image_topic(frame_topic: &str) -> String {
    format!(
        "/{}/image",
        frame_topic
            .strip_prefix("stereograsp/")
            .unwrap_or(frame_topic)
    )
}

fn stamp(ns: u64) -> foxglove::messages::Timestamp {
    foxglove::messages::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

pub fn image(h: &FrameHeader, pixels: &[u8]) -> RawImage {
    let encoding = match h.format() {
        Ok(messages::PixelFormat::Gray8) => "mono8",
        _ => "rgb8",
    };
    RawImage {
        timestamp: Some(stamp(h.capture_ns)),
        frame_id: match h.camera_id() {
            Ok(messages::CameraId::Right) => "camera_right".into(),
            _ => "camera_left".into(),
        },
        width: h.width,
        height: h.height,
        encoding: encoding.into(),
        step: h.stride,
        data: foxglove::bytes::Bytes::copy_from_slice(&pixels[..h.payload_len().min(pixels.len())]),
    }
}

/// The rotation taking +z onto `axis` (the pose's major axis), as [x, y, z, w].
fn z_to(axis: [f64; 3]) -> [f64; 4] {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    if !(n > 1e-9) {
        return [0.0, 0.0, 0.0, 1.0];
    }
    let a = [axis[0] / n, axis[1] / n, axis[2] / n];
    // Half-way quaternion between z and a: (z × a, 1 + z·a), normalised.
    let (x, y, z, w) = (-a[1], a[0], 0.0, 1.0 + a[2]);
    let m = (x * x + y * y + z * z + w * w).sqrt();
    if m < 1e-9 {
        return [1.0, 0.0, 0.0, 0.0]; // a = −z: half a turn about x
    }
    [x / m, y / m, z / m, w / m]
}

fn transform(ns: u64, child: &str, p: [f64; 3], q: [f64; 4]) -> FrameTransform {
    FrameTransform {
        timestamp: Some(stamp(ns)),
        parent_frame_id: "world".into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 {
            x: p[0],
            y: p[1],
            z: p[2],
        }),
        rotation: Some(Quaternion {
            x: q[0],
            y: q[1],
            z: q[2],
            w: q[3],
        }),
    }
}

/// Transforms to show for a raw message, if its topic has any.
pub fn transforms(topic: &str, raw: &[u8]) -> Option<FrameTransforms> {
    let t = match topic {
        topics::POSE_OBJECT | topics::POSE_HAND => {
            let p: Pose3d = read(raw, topic).ok()?;
            if p.status != PoseStatus::Valid.code() {
                return None;
            }
            let child = if topic == topics::POSE_OBJECT {
                "object"
            } else {
                "hand"
            };
            vec![transform(
                p.stamp.capture_ns,
                child,
                p.position,
                z_to(p.axis),
            )]
        }
        topics::ARM_STATE => {
            let s: ArmState = read(raw, topic).ok()?;
            vec![transform(
                s.time_ns,
                "tcp",
                s.tcp_position,
                s.tcp_orientation,
            )]
        }
        topics::GROUND_TRUTH => {
            let g: GroundTruth = read(raw, topic).ok()?;
            vec![
                transform(
                    g.time_ns,
                    "object_true",
                    g.target_position,
                    z_to(g.target_axis),
                ),
                transform(g.time_ns, "hand_true", g.hand_position, z_to(g.hand_axis)),
            ]
        }
        _ => return None,
    };
    Some(FrameTransforms { transforms: t })
}

/// world → camera_left / camera_right (optical frames: x right, y down, z forward) at
/// a head state's joints, so viewers can place the image planes in the 3D scene.
pub fn camera_transforms(head: &geometry::HeadModel, raw: &[u8]) -> Option<FrameTransforms> {
    let h: HeadState = read(raw, topics::HEAD_STATE).ok()?;
    let n = (h.joint_count as usize).min(h.joints.len());
    let mut out = Vec::with_capacity(2);
    for (cam, name) in [
        (geometry::CameraId::Left, "camera_left"),
        (geometry::CameraId::Right, "camera_right"),
    ] {
        let pose = head.camera_pose(cam, &h.joints[..n]).ok()?;
        let q = pose.rotation;
        out.push(transform(
            h.time_ns,
            name,
            pose.translation.vector.into(),
            [q.i, q.j, q.k, q.w],
        ));
    }
    Some(FrameTransforms { transforms: out })
}

/// Pinhole calibration of one camera (no distortion: the simulator has none), so
/// Foxglove can project the 3D scene into the image and draw the camera's frustum.
pub fn calibration(
    head: &geometry::HeadModel,
    cam: geometry::CameraId,
    frame_id: &str,
    ns: u64,
) -> foxglove::messages::CameraCalibration {
    let i = head.intrinsics(cam);
    foxglove::messages::CameraCalibration {
        timestamp: Some(stamp(ns)),
        frame_id: frame_id.into(),
        width: i.width,
        height: i.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// The head model of a camera config's `[head]` table (config/camera.toml), for
/// [`camera_transforms`].
pub fn head_from_config(path: &std::path::Path) -> Result<geometry::HeadModel> {
    let f = path.display();
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("--head-config {f}: cannot read: {e}"))?;
    let v: toml::Value = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{f}: {e}"))?;
    let Some(head) = v.get("head").cloned() else {
        bail!("{f}: no [head] table (expected a camera config such as config/camera.toml)");
    };
    let cfg: geometry::head::PtuHeadConfig = head
        .try_into()
        .map_err(|e| anyhow::anyhow!("{f}: head: {e}"))?;
    cfg.build().map_err(|e| anyhow::anyhow!("{f}: head.{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Encode;

    #[test]
    fn raw_bytes_round_trip_and_lengths_are_checked() {
        let mut t = EllipseTrack::default();
        t.stamp.seq = 77;
        t.center = [1.5, -2.25];
        let b = bytes_of(&t).to_vec();
        assert_eq!(b.len(), 328);
        let back: EllipseTrack = read(&b, "x").unwrap();
        assert_eq!(back, t);
        let e = read::<EllipseTrack>(&b[..100], "stereograsp/track/left/object").unwrap_err();
        assert!(
            e.to_string().contains("stereograsp/track/left/object"),
            "{e}"
        );
        assert_eq!(
            raw_schema_size(raw_schema_text(Kind::EllipseTrack).as_bytes()),
            Some(328)
        );
    }

    #[test]
    fn axis_quaternion_turns_z_onto_the_axis() {
        for a in [
            [1.0, 0.0, 0.0],
            [0.0, 0.6, 0.8],
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 1.0],
        ] {
            let [x, y, z, w] = z_to(a);
            // Rotate (0, 0, 1) by q: third column of the rotation matrix.
            let r = [
                2.0 * (x * z + w * y),
                2.0 * (y * z - w * x),
                1.0 - 2.0 * (x * x + y * y),
            ];
            for k in 0..3 {
                assert!((r[k] - a[k]).abs() < 1e-9, "{a:?} -> {r:?}");
            }
        }
    }

    #[test]
    fn display_messages_encode_with_foxglove_schemas() {
        let h = FrameHeader {
            width: 4,
            height: 2,
            stride: 12,
            pixel_format: messages::PixelFormat::Rgb8.code(),
            ..Default::default()
        };
        let img = image(&h, &[7u8; 24]);
        assert_eq!(img.data.len(), 24);
        assert_eq!(RawImage::get_schema().unwrap().name, "foxglove.RawImage");
        let mut buf = Vec::new();
        img.encode(&mut buf).unwrap();
        assert!(buf.len() > 24);
        let p = Pose3d {
            status: PoseStatus::Valid.code(),
            axis: [0.0, 0.0, 1.0],
            ..Default::default()
        };
        let tf = transforms(topics::POSE_HAND, bytes_of(&p)).unwrap();
        assert_eq!(tf.transforms[0].child_frame_id, "hand");
        let lost = Pose3d::default();
        assert!(transforms(topics::POSE_HAND, bytes_of(&lost)).is_none());
        assert_eq!(image_topic(topics::CAMERA_LEFT), "/camera/left/image");
    }
}
