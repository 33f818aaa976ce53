//! The live view of training (`trainer train --live [ADDR]`): the topics of a recording
//! ([`super::topics`]) for one training env, served over the Foxglove SDK's WebSocket server.
//!
//! It never blocks or fails the run: nothing is built while no client is connected, frames are
//! throttled to [`FRAME_INTERVAL`] (events go out every step), the server drops what a slow
//! client cannot take, and a client coming or going changes nothing. It only reads the env and
//! the cameras the policy saw, so it changes nothing of what is trained.

use super::frame::Frame;
use super::topics::{Seen, Topics};
use envsim::EnvConfig;
use envsim::camera::CameraRig;
use envsim::env::{EnvState, StepInfo};
use envsim::math::Vec3;
use envsim::obs::{AssistantAction, Observation};
use foxglove::{Context, WebSocketServerHandle};
use renderer::ImageBatch;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

/// The default address: loopback only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// The shortest time between two frames sent (events are not throttled).
pub const FRAME_INTERVAL: Duration = Duration::from_millis(100);
/// Trajectory points kept (the newest).
const TRAIL: usize = 2000;

/// The live view of one env of the collector.
pub struct Live {
    _ctx: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    topics: Topics,
    env: EnvConfig,
    rig: CameraRig,
    /// The env shown.
    pub index: usize,
    trail: Vec<Vec3>,
    task_index: usize,
    last_frame: Option<Instant>,
    addr: SocketAddr,
}

/// What the collector hands over of one step of the env shown.
pub struct LiveStep<'a> {
    pub env: &'a EnvState,
    pub obs: &'a Observation,
    pub info: &'a StepInfo,
    pub action: &'a AssistantAction,
    /// The cameras the policy saw at the step's start, and the row of the env among them.
    pub cameras: (&'a ImageBatch, usize),
    pub latent: &'a [f32],
    /// The step was the episode's first; the episode ended in it.
    pub first: bool,
    pub ended: bool,
}

impl Live {
    /// Serves the live view of env `index` of `env` on `addr`.
    pub fn start(addr: SocketAddr, env: &EnvConfig, index: usize) -> anyhow::Result<Self> {
        let ctx = Context::new();
        let topics = Topics::new(&ctx)?;
        let server = ctx
            .websocket_server()
            .name("wingman training")
            .bind(addr.ip().to_string(), addr.port())
            .start_blocking()
            .map_err(|e| crate::error::bad_input(format!("--live {addr}: {e}")))?;
        let addr = SocketAddr::new(addr.ip(), server.port());
        Ok(Self {
            _ctx: ctx,
            server: Some(server),
            topics,
            env: env.clone(),
            rig: CameraRig::new(&env.camera),
            index,
            trail: Vec::new(),
            task_index: 0,
            last_frame: None,
            addr,
        })
    }

    /// The address served (the port chosen for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Shows a step of the env; a frame at most every [`FRAME_INTERVAL`] while a client is
    /// connected.
    pub fn step(&mut self, s: &LiveStep<'_>) -> anyhow::Result<()> {
        if s.first {
            self.trail.clear();
            self.task_index = 0;
        }
        self.trail.push(s.obs.pose.position);
        if self.trail.len() > TRAIL {
            self.trail.drain(..self.trail.len() - TRAIL);
        }
        let task_before = self.task_index;
        self.task_index = s.env.task_index;
        let connected = self.server.as_ref().is_some_and(|h| h.client_count() > 0);
        if !connected {
            return Ok(());
        }
        let frame = Frame::step(
            s.env,
            &self.env,
            s.obs,
            s.info,
            Some(s.action),
            task_before,
            s.ended,
        );
        let now = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let due = self
            .last_frame
            .is_none_or(|t| t.elapsed() >= FRAME_INTERVAL);
        if !due {
            self.topics.events_at(&frame, now);
            return Ok(());
        }
        self.last_frame = Some(Instant::now());
        let seen = Seen {
            cameras: Some(s.cameras),
            latent: Some(s.latent),
        };
        let scene = &s.env.scene;
        self.topics
            .publish(scene, &self.rig, &frame, &self.trail, &seen, now)
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            // Clients are disconnected; the run does not wait for them.
            drop(server.stop());
        }
    }
}
