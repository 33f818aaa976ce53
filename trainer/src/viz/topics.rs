//! The topics of a flight in Foxglove's well-known types, the same for a recording and the live
//! view: the arena in 3D, the transform tree, both cameras, the assistant's latent, the per-step
//! plots and the events.

use super::frame::{Frame, Level};
use envsim::camera::CameraRig;
use envsim::math::{UavPose, Vec3};
use envsim::pilot::LightState;
use envsim::scene::Scene;
use foxglove::messages::{
    ArrowPrimitive, Color, CubePrimitive, FrameTransform, FrameTransforms, LinePrimitive, Log,
    Point3, Pose, Quaternion, RawImage, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp,
    Vector3, line_primitive, log,
};
use foxglove::{Channel, Context, PartialMetadata, RawChannel, Schema};
use renderer::ImageBatch;
use serde::Serialize;
use std::sync::Arc;

/// The 3D scene (`foxglove.SceneUpdate`, frame `world`).
pub const SCENE_TOPIC: &str = "/arena";
/// The transform tree (`foxglove.FrameTransforms`): `world` -> `uav` -> `camera_left`,
/// `camera_right`.
pub const TF_TOPIC: &str = "/tf";
/// Both cameras' grey images side by side, left then right (`foxglove.RawImage`, `mono8`).
pub const GREY_TOPIC: &str = "/cameras/grey";
/// Both cameras' depth side by side, millimetres (`foxglove.RawImage`, `16UC1`).
pub const DEPTH_TOPIC: &str = "/cameras/depth";
/// The assistant's mean latent of the cameras (JSON `{"step", "latent": [24]}`).
pub const LATENT_TOPIC: &str = "/assistant/latent";
/// The per-step plots (JSON, [`super::frame::Plots`]).
pub const PLOTS_TOPIC: &str = "/plots";
/// The events (`foxglove.Log`).
pub const EVENTS_TOPIC: &str = "/events";

/// Every topic, in the order above.
pub const TOPICS: [&str; 7] = [
    SCENE_TOPIC,
    TF_TOPIC,
    GREY_TOPIC,
    DEPTH_TOPIC,
    LATENT_TOPIC,
    PLOTS_TOPIC,
    EVENTS_TOPIC,
];

/// The channels of one flight on a Foxglove context.
pub struct Topics {
    scene: Channel<SceneUpdate>,
    tf: Channel<FrameTransforms>,
    grey: Channel<RawImage>,
    depth: Channel<RawImage>,
    latent: Arc<RawChannel>,
    plots: Arc<RawChannel>,
    events: Channel<Log>,
}

/// What a step's camera images and latent are, where there are any.
pub struct Seen<'a> {
    /// A batch from `Renderer::render_cameras` and the row of the flight's env in it.
    pub cameras: Option<(&'a ImageBatch, usize)>,
    pub latent: Option<&'a [f32]>,
}

/// A JSON channel whose schema is inferred from `example`.
fn json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    example: &impl Serialize,
) -> anyhow::Result<Arc<RawChannel>> {
    let schema = crate::mcaplog::schema_of(&serde_json::to_value(example)?);
    Ok(ctx
        .channel_builder(topic)
        .message_encoding("json")
        .schema(Schema::new(
            topic,
            "jsonschema",
            serde_json::to_vec(&schema)?,
        ))
        .build_raw()?)
}

#[derive(Serialize)]
struct Latent<'a> {
    step: u32,
    latent: &'a [f32],
}

impl Topics {
    /// The channels on `ctx`.
    pub fn new(ctx: &Arc<Context>) -> anyhow::Result<Self> {
        let example = Frame::example().plots();
        Ok(Self {
            scene: ctx.channel_builder(SCENE_TOPIC).build(),
            tf: ctx.channel_builder(TF_TOPIC).build(),
            grey: ctx.channel_builder(GREY_TOPIC).build(),
            depth: ctx.channel_builder(DEPTH_TOPIC).build(),
            latent: json_channel(
                ctx,
                LATENT_TOPIC,
                &Latent {
                    step: 0,
                    latent: &[0.0],
                },
            )?,
            plots: json_channel(ctx, PLOTS_TOPIC, &example)?,
            events: ctx.channel_builder(EVENTS_TOPIC).build(),
        })
    }

    /// Whether any sink (a file, a connected client) takes the scene.
    pub fn watched(&self) -> bool {
        self.scene.has_sinks()
    }

    /// Publishes `frame` of a flight over `scene` at `time_ns`: the arena with the UAV's
    /// `trail` so far, the transforms, what it `saw`, the plots and the events.
    pub fn publish(
        &self,
        scene: &Scene,
        rig: &CameraRig,
        frame: &Frame,
        trail: &[Vec3],
        seen: &Seen<'_>,
        time_ns: u64,
    ) -> anyhow::Result<()> {
        let at = PartialMetadata::with_log_time(time_ns);
        let stamp = Some(timestamp(time_ns));
        self.events_at(frame, time_ns);
        self.scene
            .log_with_meta(&arena(scene, frame, trail, stamp), at);
        self.tf
            .log_with_meta(&transforms(frame.pose, rig, stamp), at);
        if let Some((batch, row)) = seen.cameras {
            let (grey, depth) = images(batch, row, stamp);
            self.grey.log_with_meta(&grey, at);
            self.depth.log_with_meta(&depth, at);
        }
        if let Some(latent) = seen.latent {
            let msg = Latent {
                step: frame.step,
                latent,
            };
            self.latent.log_with_meta(&serde_json::to_vec(&msg)?, at);
        }
        self.plots
            .log_with_meta(&serde_json::to_vec(&frame.plots())?, at);
        Ok(())
    }

    /// Publishes only the events of `frame` (the live view between throttled frames).
    pub fn events_at(&self, frame: &Frame, time_ns: u64) {
        let at = PartialMetadata::with_log_time(time_ns);
        for e in &frame.events {
            let level = match e.level {
                Level::Info => log::Level::Info,
                Level::Warning => log::Level::Warning,
                Level::Error => log::Level::Error,
            };
            self.events.log_with_meta(
                &Log {
                    timestamp: Some(timestamp(time_ns)),
                    level: level as i32,
                    message: format!("step {}: {}", frame.step, e.text),
                    name: "flight".into(),
                    file: String::new(),
                    line: 0,
                },
                at,
            );
        }
    }
}

/// Nanoseconds as a Foxglove timestamp.
fn timestamp(time_ns: u64) -> Timestamp {
    Timestamp::new(
        (time_ns / 1_000_000_000) as u32,
        (time_ns % 1_000_000_000) as u32,
    )
}

fn v3(v: Vec3) -> Vector3 {
    Vector3 {
        x: v.x.into(),
        y: v.y.into(),
        z: v.z.into(),
    }
}

fn yaw_q(yaw: f32) -> Quaternion {
    let h = f64::from(yaw) / 2.0;
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: h.sin(),
        w: h.cos(),
    }
}

fn pose(position: Vec3, yaw: f32) -> Option<Pose> {
    Some(Pose {
        position: Some(v3(position)),
        orientation: Some(yaw_q(yaw)),
    })
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn cube(position: Vec3, yaw: f32, size: Vec3, color: Option<Color>) -> CubePrimitive {
    CubePrimitive {
        pose: pose(position, yaw),
        size: Some(v3(size)),
        color,
    }
}

fn entity(id: &str, stamp: Option<Timestamp>) -> SceneEntity {
    SceneEntity {
        timestamp: stamp,
        frame_id: "world".into(),
        id: id.into(),
        ..SceneEntity::default()
    }
}

/// Side of the UAV's box in the scene, metres.
const UAV_SIZE: f32 = 0.35;

/// The arena: platforms (the goal in orange, the others grey) with their orientation marker,
/// the pilot's goal estimate (a blue arrow), the wall ring, the UAV with its heading and the
/// lights it shows, and its trajectory so far.
fn arena(scene: &Scene, frame: &Frame, trail: &[Vec3], stamp: Option<Timestamp>) -> SceneUpdate {
    let goal = frame.task.map(|(_, p)| p);
    let mut platforms = entity("platforms", stamp);
    for (i, p) in scene.platforms.iter().enumerate() {
        let color = if goal == Some(i) {
            rgba(1.0, 0.55, 0.1, 1.0)
        } else {
            rgba(0.6, 0.6, 0.6, 1.0)
        };
        let c = p.top_center();
        platforms.cubes.push(cube(
            Vec3::new(c.x, c.y, 0.5 * p.height),
            p.yaw,
            Vec3::new(p.width, p.length, p.height),
            color,
        ));
        // The marker corner (+x +y), a small dark square on the top face.
        let m = 0.15f32.min(0.4 * p.width.min(p.length));
        let corner = p.top_corners()[0];
        let inward = envsim::math::rotate_z(Vec3::new(-0.5 * m, -0.5 * m, 0.0), p.yaw);
        platforms.cubes.push(cube(
            corner + inward + Vec3::new(0.0, 0.0, 0.005),
            p.yaw,
            Vec3::new(m, m, 0.01),
            rgba(0.05, 0.05, 0.05, 1.0),
        ));
    }
    let wall = scene.arena.wall_radius;
    let ring: Vec<Point3> = (0..=64)
        .map(|k| {
            let a = f64::from(k) / 64.0 * std::f64::consts::TAU;
            Point3 {
                x: f64::from(wall) * a.cos(),
                y: f64::from(wall) * a.sin(),
                z: 0.0,
            }
        })
        .collect();
    platforms.lines.push(LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        thickness: 0.03,
        points: ring,
        color: rgba(0.3, 0.3, 0.3, 1.0),
        ..LinePrimitive::default()
    });

    let mut estimate = entity("goal_estimate", stamp);
    if frame.task.is_some() {
        let e = frame.estimate;
        let top = goal.map_or(0.0, |g| scene.platforms[g].height);
        estimate.arrows.push(ArrowPrimitive {
            pose: pose(Vec3::new(e.position.x, e.position.y, top + 0.05), e.yaw),
            shaft_length: 0.35,
            shaft_diameter: 0.05,
            head_length: 0.15,
            head_diameter: 0.12,
            color: rgba(0.2, 0.4, 1.0, 0.9),
        });
        estimate.spheres.push(SpherePrimitive {
            pose: pose(Vec3::new(e.position.x, e.position.y, top + 0.05), 0.0),
            size: Some(v3(Vec3::splat(0.12))),
            color: rgba(0.2, 0.4, 1.0, 0.9),
        });
    }

    let p = frame.pose;
    let mut uav = entity("uav", stamp);
    uav.cubes.push(cube(
        p.position,
        p.yaw,
        Vec3::new(UAV_SIZE, UAV_SIZE, 0.08),
        rgba(0.15, 0.15, 0.2, 1.0),
    ));
    uav.arrows.push(ArrowPrimitive {
        pose: pose(p.position, p.yaw),
        shaft_length: 0.3,
        shaft_diameter: 0.04,
        head_length: 0.12,
        head_diameter: 0.1,
        color: rgba(1.0, 1.0, 0.2, 1.0),
    });
    let (red, green) = frame.lights_shown();
    let light = match (red, green) {
        (true, true) => rgba(1.0, 0.8, 0.0, 1.0),
        (true, false) => rgba(1.0, 0.1, 0.1, 1.0),
        (false, true) => rgba(0.1, 0.9, 0.2, 1.0),
        (false, false) => rgba(0.3, 0.3, 0.3, 0.6),
    };
    uav.spheres.push(SpherePrimitive {
        pose: pose(p.position + Vec3::new(0.0, 0.0, 0.12), 0.0),
        size: Some(v3(Vec3::splat(0.14))),
        color: light,
    });
    // The pilot's state as a ring under the UAV: red, green, frustrated (purple) or none.
    let state = match frame.light {
        LightState::NoLight => None,
        LightState::Red => rgba(1.0, 0.1, 0.1, 0.8),
        LightState::Green => rgba(0.1, 0.9, 0.2, 0.8),
        LightState::Frustrated => rgba(0.6, 0.2, 0.8, 0.8),
    };
    if state.is_some() {
        uav.spheres.push(SpherePrimitive {
            pose: pose(p.position - Vec3::new(0.0, 0.0, 0.08), 0.0),
            size: Some(v3(Vec3::new(0.5, 0.5, 0.02))),
            color: state,
        });
    }

    let mut path = entity("trajectory", stamp);
    if trail.len() >= 2 {
        path.lines.push(LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            thickness: 0.03,
            points: trail
                .iter()
                .map(|q| Point3 {
                    x: q.x.into(),
                    y: q.y.into(),
                    z: q.z.into(),
                })
                .collect(),
            color: rgba(0.1, 0.7, 1.0, 1.0),
            ..LinePrimitive::default()
        });
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![platforms, estimate, uav, path],
    }
}

/// `world` -> `uav` (the pose) -> `camera_left`, `camera_right` (their mounting; the optical
/// axis, camera +z, points down).
fn transforms(p: UavPose, rig: &CameraRig, stamp: Option<Timestamp>) -> FrameTransforms {
    let down = Quaternion {
        x: 1.0,
        y: 0.0,
        z: 0.0,
        w: 0.0,
    };
    let tf = |parent: &str, child: &str, t: Vec3, r: Quaternion| FrameTransform {
        timestamp: stamp,
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(v3(t)),
        rotation: Some(r),
    };
    FrameTransforms {
        transforms: vec![
            tf("world", "uav", p.position, yaw_q(p.yaw)),
            tf("uav", "camera_left", rig.left, down),
            tf("uav", "camera_right", rig.right, down),
        ],
    }
}

/// Both cameras of env `row` of `batch` side by side: grey (`mono8`) and depth (`16UC1`, mm).
fn images(batch: &ImageBatch, row: usize, stamp: Option<Timestamp>) -> (RawImage, RawImage) {
    let (w, h) = (batch.width, batch.height);
    let mut grey = vec![0u8; 2 * w * h];
    let mut depth = vec![0u8; 4 * w * h];
    for side in 0..2 {
        let g = batch.channel(2 * row + side, ImageBatch::GRAY);
        let d = batch.channel(2 * row + side, ImageBatch::DEPTH);
        for y in 0..h {
            for x in 0..w {
                let (src, dst) = (y * w + x, y * 2 * w + side * w + x);
                grey[dst] = (g[src].clamp(0.0, 1.0) * 255.0).round() as u8;
                let mm = (d[src] * 1000.0).round().clamp(0.0, 65535.0) as u16;
                depth[2 * dst..2 * dst + 2].copy_from_slice(&mm.to_le_bytes());
            }
        }
    }
    let image = |encoding: &str, step: usize, data: Vec<u8>, frame: &str| RawImage {
        timestamp: stamp,
        frame_id: frame.into(),
        width: (2 * w) as u32,
        height: h as u32,
        encoding: encoding.into(),
        step: step as u32,
        data: data.into(),
    };
    (
        image("mono8", 2 * w, grey, "camera_left"),
        image("16UC1", 4 * w, depth, "camera_left"),
    )
}
