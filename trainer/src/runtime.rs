//! The policy runtime: what a trained policy needs to fly, shared by the training collector,
//! evaluation during training and `trainer eval`. [`Acting`] is one step of perception and
//! acting: render both low-fidelity cameras of every env, encode them into mean latents in one
//! batch, build each env's records and its window of `n` lags (front-padded with mask 0,
//! exactly as the replay pads them), and run the deterministic policy on the batch.
//! [`open_acting`] opens it for an env config (the frozen encoder checked against the cameras);
//! [`PolicyAssistant`] flies a policy through it as a validation assistant.

use crate::error::bad_input;
use crate::perception::encoder::FrozenEncoder;
use crate::records::{ACTOR_DIM, Scales, StepRecords, step_records};
use crate::rl::shared_td3::Policy;
use anyhow::Context;
use burn::module::Module;
use burn::prelude::*;
use burn::tensor::TensorData;
use envsim::EpisodeSpec;
use envsim::obs::{AssistantAction, LATENT_DIM, Observation, TemporalRecord};
use envsim::scene::Scene;
use envsim::validation::Assistant;
use renderer::{EnvView, Fidelity, ImageBatch, Renderer, RendererConfig};
use std::path::Path;

pub const LAG: usize = TemporalRecord::DIM;
pub const ACT: usize = AssistantAction::DIM;

/// One env's inputs to a step.
pub struct EnvInput<'a> {
    pub scene: &'a Scene,
    pub obs: &'a Observation,
    /// The lag records of the episode so far, newest last (at most `n` are used).
    pub window: &'a [f32],
    /// The previous step's mean latent (zeros at the episode start).
    pub prev_latent: &'a [f32; LATENT_DIM],
    /// Seed of the scene's high-fidelity appearance (unused in low fidelity).
    pub appearance_seed: u64,
}

/// What one step computed for each env, in input order.
pub struct Acted {
    pub records: Vec<StepRecords>,
    pub latents: Vec<[f32; LATENT_DIM]>,
    /// The policy's actions `[envs, 7]`, in [-1, 1], before exploration noise.
    pub actions: Vec<f32>,
}

/// Where the latents come from.
enum Sight {
    /// The cameras rendered and encoded by the frozen encoder.
    Cameras(Box<Renderer>),
    /// Perfect perception of the rig's view in place of the latent
    /// ([`envsim::camera::CameraRig::true_view`], `perception.privileged`): a diagnostic.
    TrueView(envsim::camera::CameraRig),
}

/// The renderer, the frozen encoder and the sizes the policy loop needs.
pub struct Acting {
    sight: Sight,
    encoder: FrozenEncoder,
    scales: Scales,
    seq_len: usize,
    cams: ImageBatch,
}

impl Acting {
    pub fn new(renderer: Renderer, encoder: FrozenEncoder, scales: Scales, seq_len: usize) -> Self {
        Self::with_sight(Sight::Cameras(Box::new(renderer)), encoder, scales, seq_len)
    }

    /// Acting on perfect perception of `rig`'s view instead of the encoded cameras.
    pub fn privileged(
        rig: envsim::camera::CameraRig,
        encoder: FrozenEncoder,
        scales: Scales,
        seq_len: usize,
    ) -> Self {
        Self::with_sight(Sight::TrueView(rig), encoder, scales, seq_len)
    }

    fn with_sight(sight: Sight, encoder: FrozenEncoder, scales: Scales, seq_len: usize) -> Self {
        Self {
            sight,
            encoder,
            scales,
            seq_len,
            cams: ImageBatch::zeros(0, 0, 0),
        }
    }

    pub fn seq_len(&self) -> usize {
        self.seq_len
    }

    /// The cameras of the last [`Acting::act`], image `2 * row + side` (side 0 left, 1 right)
    /// for its env `row`.
    pub fn cameras(&self) -> &ImageBatch {
        &self.cams
    }

    /// One step of perception and acting for `envs`. Changes nothing but scratch buffers: the
    /// caller appends each record's lag to its window ([`push_lag`]) once the step is taken.
    pub fn act(&mut self, policy: &Policy, envs: &[EnvInput<'_>]) -> anyhow::Result<Acted> {
        let a = envs.len();
        let n = self.seq_len;
        let mut latents = vec![[0.0; LATENT_DIM]; a];
        match &mut self.sight {
            Sight::Cameras(renderer) => {
                let views: Vec<EnvView> = envs
                    .iter()
                    .map(|e| EnvView {
                        scene: e.scene,
                        pose: e.obs.pose,
                        appearance_seed: e.appearance_seed,
                    })
                    .collect();
                renderer
                    .render_cameras_into(&views, Fidelity::Low, &mut self.cams)
                    .context("rendering the policy loop's cameras")?;
                self.encoder.encode_into(&self.cams, &mut latents)?;
            }
            Sight::TrueView(rig) => {
                for (l, e) in latents.iter_mut().zip(envs) {
                    *l = rig.true_view(e.scene, &e.obs.pose);
                }
            }
        }

        let mut s_t = vec![0.0; a * n * LAG];
        let mut mask = vec![0.0; a * n];
        let mut s_a = vec![0.0; a * ACTOR_DIM];
        let mut records = Vec::with_capacity(a);
        for (row, e) in envs.iter().enumerate() {
            let r = step_records(e.obs, e.prev_latent, &latents[row], self.scales);
            let w = e.window;
            let old = (w.len() / LAG).min(n - 1); // lags kept from before, then this one
            let at = (row * n + n - old - 1) * LAG;
            s_t[at..at + old * LAG].copy_from_slice(&w[w.len() - old * LAG..]);
            s_t[(row * n + n - 1) * LAG..(row * n + n) * LAG].copy_from_slice(&r.lag);
            mask[row * n + n - old - 1..(row + 1) * n].fill(1.0);
            s_a[row * ACTOR_DIM..(row + 1) * ACTOR_DIM].copy_from_slice(&r.s_a);
            records.push(r);
        }
        // The policy's own device (the learner's backend), not necessarily the encoder's.
        let dev = policy
            .actor
            .devices()
            .first()
            .cloned()
            .unwrap_or_else(|| self.encoder.device().clone());
        let out = policy.act(
            Tensor::<3>::from_data(TensorData::new(s_t, [a, n, LAG]), &dev),
            Tensor::<2>::from_data(TensorData::new(mask, [a, n]), &dev),
            Tensor::<2>::from_data(TensorData::new(s_a, [a, ACTOR_DIM]), &dev),
        );
        let actions = out
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| anyhow::anyhow!("policy output: {e:?}"))?;
        Ok(Acted {
            records,
            latents,
            actions,
        })
    }
}

/// Appends one lag record to an episode's window, keeping the newest `n`.
pub fn push_lag(window: &mut Vec<f32>, lag: &[f32], n: usize) {
    window.extend_from_slice(lag);
    if window.len() > n * LAG {
        window.drain(..window.len() - n * LAG);
    }
}

/// The perception and acting for the cameras of `env`: the frozen encoder in `encoder_dir`
/// (checked against the cameras; `origin` names the config they come from in errors), a
/// renderer of the rig (`None`: perfect perception of the rig's view instead, the
/// `perception.privileged` diagnostic), and windows of `seq_len` lags.
pub fn open_acting(
    encoder_dir: &Path,
    origin: &str,
    env: &envsim::EnvConfig,
    renderer_cfg: Option<&RendererConfig>,
    seq_len: usize,
) -> anyhow::Result<Acting> {
    let plain = crate::rl::device::plain_device(Default::default()).map_err(bad_input)?;
    let encoder = FrozenEncoder::load(encoder_dir, &plain)
        .map_err(|e| bad_input(format!("{}: {e:#}", encoder_dir.display())))?;
    check_encoder(env, &encoder, encoder_dir, origin)?;
    let rig = envsim::camera::CameraRig::new(&env.camera);
    let scales = crate::records::Scales::from_env(env);
    let Some(renderer_cfg) = renderer_cfg else {
        tracing::info!("perception: privileged (the true view in place of the latent)");
        return Ok(Acting::privileged(rig, encoder, scales, seq_len));
    };
    let renderer = Renderer::new(renderer_cfg, &rig)?;
    tracing::info!("renderer: {}", renderer.adapter().name);
    Ok(Acting::new(renderer, encoder, scales, seq_len))
}

/// The encoder in `encoder_dir` must see the cameras `env` describes and produce the env's
/// latent; `origin` names the config in the error.
pub fn check_encoder(
    env: &envsim::EnvConfig,
    enc: &FrozenEncoder,
    encoder_dir: &Path,
    origin: &str,
) -> anyhow::Result<()> {
    let d = enc.meta.dims;
    let cam = &env.camera;
    if (d.cam_width, d.cam_height) != (cam.width as usize, cam.height as usize) {
        return Err(bad_input(format!(
            "config {origin}: field `env.camera`: the encoder {} was trained on {} x {} images, the env renders {} x {}",
            encoder_dir.display(),
            d.cam_width,
            d.cam_height,
            cam.width,
            cam.height
        )));
    }
    if enc.latent() != LATENT_DIM {
        return Err(bad_input(format!(
            "config {origin}: field `perception.encoder`: latent width {} but the policy expects {LATENT_DIM}",
            enc.latent(),
        )));
    }
    Ok(())
}

/// A trained policy as a validation assistant.
pub struct PolicyAssistant {
    acting: Acting,
    policy: Policy,
    scenes: Vec<Option<Scene>>,
    windows: Vec<Vec<f32>>,
    prev_latent: Vec<[f32; LATENT_DIM]>,
    /// The first failure of a step (rendering, encoding): the protocol cannot fail, so the
    /// error waits here and is reported after the run.
    error: Option<anyhow::Error>,
}

impl PolicyAssistant {
    /// The policy acting through `acting` in up to `envs` envs at once.
    pub fn new(acting: Acting, policy: Policy, envs: usize) -> Self {
        Self {
            acting,
            policy,
            scenes: vec![None; envs],
            windows: vec![Vec::new(); envs],
            prev_latent: vec![[0.0; LATENT_DIM]; envs],
            error: None,
        }
    }

    /// Flies `policy` from now on.
    pub fn set_policy(&mut self, policy: Policy) {
        self.policy = policy;
    }

    /// The first error of a step, if any (the protocol's actions after it were zeros).
    pub fn take_error(&mut self) -> Option<anyhow::Error> {
        self.error.take()
    }
}

impl Assistant for PolicyAssistant {
    fn begin_episode(&mut self, slot: usize, spec: &EpisodeSpec) {
        self.scenes[slot] = Some(spec.scene.clone());
        self.windows[slot].clear();
        self.prev_latent[slot] = [0.0; LATENT_DIM];
    }

    fn act(&mut self, obs: &[Observation]) -> Vec<AssistantAction> {
        let mut actions = vec![AssistantAction::default(); obs.len()];
        if self.error.is_some() {
            return actions;
        }
        let slots: Vec<usize> = (0..obs.len())
            .filter(|&i| self.scenes[i].is_some())
            .collect();
        let inputs: Vec<EnvInput> = slots
            .iter()
            .map(|&i| EnvInput {
                scene: self.scenes[i].as_ref().expect("filtered"),
                obs: &obs[i],
                window: &self.windows[i],
                prev_latent: &self.prev_latent[i],
                appearance_seed: i as u64,
            })
            .collect();
        let acted = match self.acting.act(&self.policy, &inputs) {
            Ok(a) => a,
            Err(e) => {
                self.error = Some(e);
                return actions;
            }
        };
        let n = self.acting.seq_len();
        for (row, &i) in slots.iter().enumerate() {
            push_lag(&mut self.windows[i], &acted.records[row].lag, n);
            self.prev_latent[i] = acted.latents[row];
            actions[i] = AssistantAction::from_slice(&acted.actions[row * ACT..(row + 1) * ACT]);
        }
        actions
    }
}
