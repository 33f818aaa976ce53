//! Recorded flights of an evaluation: for each recorded episode of the protocol's work list and
//! each flight (assisted, the pilot alone) an MCAP in Foxglove's well-known types
//! ([`super::topics`]), written while the protocol flies, beside a top-down PNG of both flights
//! of the pilot and a GIF of the assisted one.
//!
//! The recorder only reads what the protocol flies ([`envsim::validation::Watcher`]): the
//! figures are the same with and without it. It renders both cameras itself at every recorded
//! step (the renderer is deterministic, so they are the images the assistant saw) and, for a
//! trained policy's flight, encodes them with the assistant's frozen encoder into the latent
//! the policy acts on. The exported encoder carries no decoder, so a recording holds the latent
//! itself, not a reconstruction of it.

use super::frame::Frame;
use super::topdown::{self, Mark, Thumb, Track};
use super::topics::{Seen, Topics};
use crate::fsio::Pending;
use crate::perception::FrozenEncoder;
use envsim::EnvConfig;
use envsim::camera::CameraRig;
use envsim::env::{EnvState, StepInfo};
use envsim::math::Vec3;
use envsim::obs::{AssistantAction, Observation};
use envsim::scene::Scene;
use envsim::validation::{Episode, Protocol, Watcher};
use foxglove::{Context, McapWriteOptions, McapWriterHandle};
use renderer::{EnvView, Fidelity, ImageBatch, Renderer, RendererConfig};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// The recordings' directory in an evaluation's output directory.
pub const RECORDINGS_DIR: &str = "recordings";

/// Which episodes are recorded: the first `n` missions of every beta, flown by the first
/// pilot (`--record N`), or every episode of the protocol (`--record all`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Selection {
    First(u32),
    All,
}

impl Selection {
    /// `N` or `all`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "all" => Ok(Self::All),
            n => n
                .parse::<u32>()
                .ok()
                .filter(|&n| n > 0)
                .map(Self::First)
                .ok_or_else(|| format!("expected a positive number or `all`, got `{n}`")),
        }
    }

    pub fn selects(&self, e: &Episode) -> bool {
        match *self {
            Self::All => true,
            Self::First(n) => e.pilot_seed == 0 && e.mission < n,
        }
    }

    /// Episodes it selects of `protocol`.
    pub fn count(&self, protocol: &Protocol) -> usize {
        let missions = envsim::EpisodeSpec::validation_count();
        match *self {
            Self::All => protocol.episodes(),
            Self::First(n) => protocol.betas.len() * missions.min(n as usize),
        }
    }
}

/// The file stem of an episode's recordings: `beta-0.50-mission-1` (`-pilot-K` for pilot
/// seeds after the first).
pub fn stem(e: &Episode) -> String {
    let mut s = format!("beta-{:.2}-mission-{}", e.beta, e.mission);
    if e.pilot_seed > 0 {
        s += &format!("-pilot-{}", e.pilot_seed);
    }
    s
}

/// The renderer of the cameras and the assistant's encoder (a trained policy only).
pub struct Eyes {
    renderer: Renderer,
    encoder: Option<FrozenEncoder>,
    cams: ImageBatch,
}

impl Eyes {
    /// A renderer of `env`'s cameras and the frozen encoder in `encoder` (checked against
    /// them; `origin` names the config in errors).
    pub fn open(
        env: &EnvConfig,
        renderer_cfg: &RendererConfig,
        encoder: Option<(&Path, &str)>,
    ) -> anyhow::Result<Self> {
        let rig = CameraRig::new(&env.camera);
        let renderer = Renderer::new(renderer_cfg, &rig)?;
        let encoder = match encoder {
            Some((dir, origin)) => {
                let plain = crate::rl::device::plain_device(Default::default())
                    .map_err(crate::error::bad_input)?;
                let enc = FrozenEncoder::load(dir, &plain)
                    .map_err(|e| crate::error::bad_input(format!("{}: {e:#}", dir.display())))?;
                crate::runtime::check_encoder(env, &enc, dir, origin)?;
                Some(enc)
            }
            None => None,
        };
        Ok(Self {
            renderer,
            encoder,
            cams: ImageBatch::zeros(0, 0, 0),
        })
    }

    /// Both cameras at `obs` in `scene`, and their mean latent when `latent` and there is an
    /// encoder.
    fn see(
        &mut self,
        scene: &Scene,
        obs: &Observation,
        latent: bool,
    ) -> anyhow::Result<Option<Vec<f32>>> {
        let view = EnvView {
            scene,
            pose: obs.pose,
            appearance_seed: 0,
        };
        self.renderer
            .render_cameras_into(&[view], Fidelity::Low, &mut self.cams)?;
        match (&mut self.encoder, latent) {
            (Some(enc), true) => Ok(Some(enc.encode(&self.cams)?)),
            _ => Ok(None),
        }
    }
}

/// One flight of an episode being recorded.
struct Recording {
    ctx: Arc<Context>,
    topics: Topics,
    writer: Option<McapWriterHandle<BufWriter<File>>>,
    pending: Option<Pending>,
    path: PathBuf,
    scene: Scene,
    trail: Vec<Vec3>,
    marks: Vec<Mark>,
    thumbs: Vec<Thumb>,
    task_index: usize,
}

/// A finished flight: what the pictures need.
struct Flown {
    scene: Scene,
    marks: Vec<Mark>,
    thumbs: Vec<Thumb>,
}

/// What [`Recorder::finish`] wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recorded {
    /// The MCAPs, PNGs and GIFs, in the order written.
    pub files: Vec<String>,
}

/// Records the selected episodes of both flights of an evaluation into `dir`.
pub struct Recorder {
    env: EnvConfig,
    rig: CameraRig,
    selection: Selection,
    dir: PathBuf,
    eyes: Mutex<Eyes>,
    live: Mutex<BTreeMap<(String, bool), Recording>>,
    flown: Mutex<BTreeMap<(String, bool), Flown>>,
    files: Mutex<Vec<String>>,
    error: Mutex<Option<anyhow::Error>>,
}

/// One flight's view of the recorder, as the protocol's watcher.
pub struct Watch<'a> {
    recorder: &'a Recorder,
    assisted: bool,
}

impl Recorder {
    /// A recorder of `selection` into `dir` (created) that sees with `eyes`.
    pub fn new(
        env: &EnvConfig,
        selection: Selection,
        dir: &Path,
        eyes: Eyes,
    ) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .map_err(|e| crate::error::bad_input(format!("{}: {e}", dir.display())))?;
        Ok(Self {
            env: env.clone(),
            rig: CameraRig::new(&env.camera),
            selection,
            dir: dir.to_path_buf(),
            eyes: Mutex::new(eyes),
            live: Mutex::new(BTreeMap::new()),
            flown: Mutex::new(BTreeMap::new()),
            files: Mutex::new(Vec::new()),
            error: Mutex::new(None),
        })
    }

    /// The watcher of the assisted flight (`assisted`) or of the pilot alone.
    pub fn watch(&self, assisted: bool) -> Watch<'_> {
        Watch {
            recorder: self,
            assisted,
        }
    }

    fn fail(&self, e: anyhow::Error) {
        let mut slot = self.error.lock().expect("recorder error lock");
        if slot.is_none() {
            *slot = Some(e);
        }
    }

    fn begin(
        &self,
        e: &Episode,
        assisted: bool,
        env: &EnvState,
        obs: &Observation,
    ) -> anyhow::Result<()> {
        let flight = if assisted { "assisted" } else { "alone" };
        let path = self.dir.join(format!("{}-{flight}.mcap", stem(e)));
        let ctx = Context::new();
        let topics = Topics::new(&ctx)?;
        let (pending, file) = Pending::create(&path)?;
        let writer = ctx
            .mcap_writer_with_options(
                McapWriteOptions::new()
                    .compression(None)
                    .chunk_size(Some(1 << 20))
                    .library("wingman-trainer"),
            )
            .create(BufWriter::new(file))?;
        let mut rec = Recording {
            ctx,
            topics,
            writer: Some(writer),
            pending: Some(pending),
            path,
            scene: env.scene.clone(),
            trail: Vec::new(),
            marks: Vec::new(),
            thumbs: Vec::new(),
            task_index: env.task_index,
        };
        self.record(&mut rec, Frame::start(env, &self.env, obs), obs, assisted)?;
        self.live
            .lock()
            .expect("recorder lock")
            .insert((stem(e), assisted), rec);
        Ok(())
    }

    fn record(
        &self,
        rec: &mut Recording,
        frame: Frame,
        obs: &Observation,
        assisted: bool,
    ) -> anyhow::Result<()> {
        rec.trail.push(frame.pose.position);
        let (red, green) = frame.lights_shown();
        rec.marks.push(Mark {
            pose: frame.pose,
            goal: frame.task.map(|(_, g)| g),
            estimate: (frame.estimate.position, frame.estimate.yaw),
            red,
            green,
        });
        let mut eyes = self.eyes.lock().expect("recorder eyes lock");
        let latent = eyes.see(&rec.scene, obs, assisted)?;
        let cams = &eyes.cams;
        if assisted {
            rec.thumbs.push(thumb(cams));
        }
        let seen = Seen {
            cameras: Some((cams, 0)),
            latent: latent.as_deref(),
        };
        rec.topics.publish(
            &rec.scene,
            &self.rig,
            &frame,
            &rec.trail,
            &seen,
            frame.time_ns,
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn step(
        &self,
        e: &Episode,
        assisted: bool,
        env: &EnvState,
        obs: &Observation,
        info: &StepInfo,
        action: Option<&AssistantAction>,
        ended: bool,
    ) -> anyhow::Result<()> {
        let key = (stem(e), assisted);
        let mut rec = match self.live.lock().expect("recorder lock").remove(&key) {
            Some(r) => r,
            None => return Ok(()), // its start failed, and said so
        };
        let frame = Frame::step(env, &self.env, obs, info, action, rec.task_index, ended);
        rec.task_index = env.task_index;
        self.record(&mut rec, frame, obs, assisted)?;
        if !ended {
            self.live.lock().expect("recorder lock").insert(key, rec);
            return Ok(());
        }
        let writer = rec.writer.take().expect("an open recording");
        let file = writer
            .close()?
            .into_inner()
            .map_err(|e| anyhow::anyhow!("flushing {}: {}", rec.path.display(), e.error()))?;
        drop(rec.ctx);
        rec.pending
            .take()
            .expect("an open recording")
            .commit(file)?;
        self.files
            .lock()
            .expect("recorder lock")
            .push(rec.path.display().to_string());
        let flown = Flown {
            scene: rec.scene,
            marks: rec.marks,
            thumbs: rec.thumbs,
        };
        // Both flights of the episode done: its pictures now, and nothing of it kept.
        let other = {
            let mut done = self.flown.lock().expect("recorder lock");
            match done.remove(&(key.0.clone(), !assisted)) {
                Some(other) => Some(other),
                None => {
                    done.insert(key.clone(), flown);
                    return Ok(());
                }
            }
        };
        let (a, b) = (Some(flown), other);
        let (assisted_flight, alone) = if assisted { (a, b) } else { (b, a) };
        let files = self.pictures(&key.0, assisted_flight.as_ref(), alone.as_ref())?;
        self.files.lock().expect("recorder lock").extend(files);
        Ok(())
    }

    /// The top-down PNG of an episode's flights and the GIF of the assisted one.
    fn pictures(
        &self,
        stem: &str,
        assisted: Option<&Flown>,
        alone: Option<&Flown>,
    ) -> anyhow::Result<Vec<String>> {
        let mut tracks = Vec::new();
        if let Some(a) = assisted {
            tracks.push(Track {
                name: "assisted",
                color: topdown::ASSISTED,
                marks: &a.marks,
            });
        }
        if let Some(a) = alone {
            tracks.push(Track {
                name: "the pilot alone",
                color: topdown::ALONE,
                marks: &a.marks,
            });
        }
        let Some(scene) = assisted.or(alone).map(|f| &f.scene) else {
            return Ok(Vec::new());
        };
        let png = self.dir.join(format!("{stem}.png"));
        let title = format!("{stem}: both flights from above");
        topdown::write_png(&png, scene, &tracks, &title)?;
        let mut files = vec![png.display().to_string()];
        if let Some(a) = assisted {
            let gif = self.dir.join(format!("{stem}-assisted.gif"));
            topdown::write_gif(&gif, &a.scene, &a.marks, &a.thumbs, self.env.step_dt_s)?;
            files.push(gif.display().to_string());
        }
        Ok(files)
    }

    /// After the flights: the first error of a recording, else the pictures of the episodes
    /// flown once (the pilot alone of `--assistant none`) and every file written, sorted.
    pub fn finish(self) -> anyhow::Result<Recorded> {
        if let Some(e) = self.error.lock().expect("recorder error lock").take() {
            return Err(e.context("recording the flights"));
        }
        let single = std::mem::take(&mut *self.flown.lock().expect("recorder lock"));
        let mut files = std::mem::take(&mut *self.files.lock().expect("recorder lock"));
        for ((stem, assisted), flight) in &single {
            let (a, b) = if *assisted {
                (Some(flight), None)
            } else {
                (None, Some(flight))
            };
            files.extend(self.pictures(stem, a, b)?);
        }
        files.sort();
        Ok(Recorded { files })
    }
}

/// Both grey images of a batch's first env side by side at half size: a GIF frame's cameras.
fn thumb(cams: &ImageBatch) -> Thumb {
    let (w, h) = (cams.width / 2, cams.height / 2);
    let mut grey = vec![0u8; 2 * w * h];
    for side in 0..2 {
        let g = cams.channel(side, ImageBatch::GRAY);
        for y in 0..h {
            for x in 0..w {
                let mean = [(0, 0), (0, 1), (1, 0), (1, 1)]
                    .iter()
                    .map(|&(dy, dx)| g[(2 * y + dy) * cams.width + 2 * x + dx])
                    .sum::<f32>()
                    / 4.0;
                grey[y * 2 * w + side * w + x] = (mean.clamp(0.0, 1.0) * 255.0).round() as u8;
            }
        }
    }
    Thumb {
        width: 2 * w,
        height: h,
        grey,
    }
}

impl Watcher for Watch<'_> {
    fn watches(&self, e: &Episode) -> bool {
        self.recorder.selection.selects(e)
    }

    fn begin(&self, e: &Episode, env: &EnvState, obs: &Observation) {
        if let Err(err) = self.recorder.begin(e, self.assisted, env, obs) {
            self.recorder.fail(err);
        }
    }

    fn step(
        &self,
        e: &Episode,
        env: &EnvState,
        obs: &Observation,
        info: &StepInfo,
        action: Option<&AssistantAction>,
        ended: bool,
    ) {
        if let Err(err) = self
            .recorder
            .step(e, self.assisted, env, obs, info, action, ended)
        {
            self.recorder.fail(err);
        }
    }
}
