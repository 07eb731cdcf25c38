//! The tasks on the real MuJoCo engine (`mujoco-rs`, MuJoCo 3.17.0), stepped as Gymnasium's
//! `MujocoEnv` steps them (gymnasium 1.4.0, `envs/mujoco/mujoco_env.py`: `ctrl ← action`,
//! `frame_skip` × `mj_step`, then `mj_rnePostConstraint` so contact forces are current), with
//! each task's observation, reward and health rule of its `*_v5.py`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_data::MjData;
use mujoco_rs::wrappers::mj_model::MjModel;
use rand::rngs::Xoshiro256PlusPlus as SmallRng;
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

use super::assets;
use super::task::{is_healthy, Task, TaskSpec, VelocityNoise, MAX_EPISODE_STEPS};
use crate::env::{Action, Env, Frame, Step};
use crate::error::EnvError;
use crate::space::Space;

/// The part of MuJoCo's state a checkpoint keeps: `mjSTATE_INTEGRATION` (time, positions,
/// velocities, activations, warm start, controls, applied forces, …), everything `mj_step`
/// reads, so a restored environment steps bit for bit as the original.
const SAVED_STATE: u32 = MjtState::mjSTATE_INTEGRATION as u32;

/// One loaded model per task, shared by every environment of the process (MuJoCo only reads
/// the model while stepping).
fn model_of(spec: &TaskSpec) -> Result<Arc<MjModel>, EnvError> {
    static MODELS: Mutex<Option<HashMap<Task, Arc<MjModel>>>> = Mutex::new(None);
    let mut models = MODELS.lock().unwrap_or_else(|e| e.into_inner());
    let models = models.get_or_insert_with(|| {
        // SAFETY: every MuJoCo call of isorl goes through a model from here, and this runs
        // once, under the lock, before the first model exists: no thread uses MuJoCo yet.
        unsafe { mujoco_rs::logging::set_log_handler(report_once) };
        HashMap::new()
    });
    if let Some(m) = models.get(&spec.task) {
        return Ok(m.clone());
    }
    let dir = assets::assets_dir().map_err(|looked| EnvError::MujocoAssets {
        id: spec.id.to_string(),
        reason: format!("no Gymnasium MuJoCo models found ({looked})"),
    })?;
    let path = dir.join(spec.xml);
    let model = MjModel::from_xml(&path).map_err(|e| EnvError::MujocoAssets {
        id: spec.id.to_string(),
        reason: format!("MuJoCo could not load {}: {e}", path.display()),
    })?;
    let model = Arc::new(model);
    let m = model.ffi();
    let (nq, nv, nu) = (m.nq as usize, m.nv as usize, m.nu as usize);
    let obs = observation_len(spec.task, nq, nv, m.nbody as usize);
    let bounded = model
        .actuator_ctrlrange()
        .iter()
        .all(|r| r[0] as f32 == -spec.action_bound && r[1] as f32 == spec.action_bound);
    if nu != spec.action_dim || obs != spec.obs_dim || !bounded {
        return Err(EnvError::MujocoAssets {
            id: spec.id.to_string(),
            reason: format!(
                "{} has {nu} actuators{} and gives {obs} observations; {} expects {} in \
                 [−{b}, {b}] and {} (another Gymnasium version?)",
                path.display(),
                if bounded {
                    ""
                } else {
                    " with other control ranges"
                },
                spec.id,
                spec.action_dim,
                spec.obs_dim,
                b = spec.action_bound,
            ),
        });
    }
    models.insert(spec.task, model.clone());
    Ok(model)
}

/// MuJoCo's warnings and errors go to stderr, each text once per process (its info messages,
/// such as compile times, nowhere), instead of MuJoCo's default
/// `MUJOCO_LOG.TXT` in the working directory. Gymnasium's XMLs use the deprecated
/// `settotalmass`; that notice is left out.
fn report_once(message: &MjLogMessage) {
    static SEEN: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let subject = message.subject();
    let level = message.level();
    let reported = matches!(level, MjtLogLevel::mjLOG_WARNING | MjtLogLevel::mjLOG_ERROR);
    if !reported || subject.contains("settotalmass") {
        return;
    }
    let mut seen = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    if !seen.iter().any(|s| s == subject) {
        eprintln!("MuJoCo {:?}: {subject} (reported once)", message.level());
        seen.push(subject.to_string());
    }
}

/// The observation length a model gives (saturating, so a foreign model is refused by the
/// length check instead of overflowing).
fn observation_len(task: Task, nq: usize, nv: usize, nbody: usize) -> usize {
    let bodies = nbody.saturating_sub(1);
    match task {
        Task::HalfCheetah | Task::Hopper | Task::Walker2d => nq.saturating_sub(1) + nv,
        // qpos[2:], qvel, clipped cfrc_ext of every body but the world.
        Task::Ant => nq.saturating_sub(2) + nv + 6 * bodies,
        // qpos[2:], qvel, cinert, cvel, qfrc_actuator[6:], cfrc_ext.
        Task::Humanoid => nq.saturating_sub(2) + nv + (10 + 6 + 6) * bodies + nv.saturating_sub(6),
    }
}

/// The terms of the last step's reward, named as Gymnasium's `info` names them
/// (`reward_forward`, `reward_ctrl`, `reward_contact`, `reward_survive`; costs negative), with
/// the forward velocity and the x position; [`Env::step_info`] hands them out.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct RewardParts {
    /// `forward_reward_weight × x_velocity`.
    forward: f64,
    /// `−ctrl_cost`.
    ctrl: f64,
    /// `−contact_cost` (0 for the planar tasks).
    contact: f64,
    /// The healthy reward (0 for HalfCheetah).
    survive: f64,
    /// Forward velocity of the tracked position.
    x_velocity: f64,
    /// `qpos[0]` after the step.
    x_position: f64,
}

/// One task on the engine, with Gymnasium's 1000-step time limit.
pub struct MujocoEnv {
    spec: &'static TaskSpec,
    data: MjData<Arc<MjModel>>,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    rng: SmallRng,
    elapsed: usize,
    needs_reset: bool,
    /// The position the forward reward differences (x, or the xy of the torso or of the
    /// centre of mass), as the task read it after the last reset or step.
    position: [f64; 2],
    parts: RewardParts,
    obs64: Vec<f64>,
}

impl MujocoEnv {
    /// The task `spec` on a fresh `mjData` (generator seeded with 0 until a seeded reset).
    pub fn new(spec: &'static TaskSpec) -> Result<Self, EnvError> {
        let model = model_of(spec)?;
        let data = MjData::try_new(model).map_err(|e| EnvError::Physics {
            id: spec.id.to_string(),
            reason: format!("mj_makeData failed: {e}"),
        })?;
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        let mut env = Self {
            spec,
            data,
            init_qpos,
            init_qvel,
            rng: SmallRng::seed_from_u64(0),
            elapsed: 0,
            needs_reset: true,
            position: [0.0; 2],
            parts: RewardParts::default(),
            obs64: vec![0.0; spec.obs_dim],
        };
        env.position = env.tracked_position();
        Ok(env)
    }

    /// The engine's data (for drawing).
    pub(crate) fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    /// The task it runs.
    pub fn spec(&self) -> &'static TaskSpec {
        self.spec
    }

    /// Joint positions (`qpos`).
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// Joint velocities (`qvel`).
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// The current observation in `f64`, as Gymnasium returns it.
    pub fn observation_f64(&self) -> &[f64] {
        &self.obs64
    }

    /// Gymnasium's `set_state(qpos, qvel)` (then `mj_forward`), starting a new episode from
    /// it: how the oracle tests put both implementations in one state.
    pub fn set_state(
        &mut self,
        qpos: &[f64],
        qvel: &[f64],
        obs: &mut [f32],
    ) -> Result<(), EnvError> {
        let m = self.data.model().ffi();
        if qpos.len() != m.nq as usize || qvel.len() != m.nv as usize {
            return Err(EnvError::BadState {
                id: self.spec.id.to_string(),
                reason: format!(
                    "qpos of {} and qvel of {} values; the model has nq = {}, nv = {}",
                    qpos.len(),
                    qvel.len(),
                    m.nq,
                    m.nv
                ),
            });
        }
        self.place(qpos, qvel);
        self.elapsed = 0;
        self.needs_reset = false;
        self.write_observation(obs);
        Ok(())
    }

    fn place(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.position = self.tracked_position();
    }

    /// What the forward reward differences: `qpos[0]` for the planar tasks, the torso's body
    /// frame xy for Ant (`main_body = 1`), the mass-weighted mean of the bodies' centres of
    /// mass for Humanoid (`mass_center`).
    fn tracked_position(&self) -> [f64; 2] {
        match self.spec.task {
            Task::HalfCheetah | Task::Hopper | Task::Walker2d => [self.data.qpos()[0], 0.0],
            Task::Ant => {
                let p = self.data.xpos()[1];
                [p[0], p[1]]
            }
            Task::Humanoid => {
                let mass = self.data.model().body_mass();
                let xipos = self.data.xipos();
                let (mut x, mut y) = (0.0, 0.0);
                for (m, p) in mass.iter().zip(xipos) {
                    x += m * p[0];
                    y += m * p[1];
                }
                let total: f64 = mass.iter().sum();
                [x / total, y / total]
            }
        }
    }

    fn write_observation(&mut self, obs: &mut [f32]) {
        let d = &self.data;
        let o = &mut self.obs64;
        o.clear();
        match self.spec.task {
            Task::HalfCheetah => {
                o.extend_from_slice(&d.qpos()[1..]);
                o.extend_from_slice(d.qvel());
            }
            Task::Hopper | Task::Walker2d => {
                o.extend_from_slice(&d.qpos()[1..]);
                o.extend(d.qvel().iter().map(|v| v.clamp(-10.0, 10.0)));
            }
            Task::Ant => {
                o.extend_from_slice(&d.qpos()[2..]);
                o.extend_from_slice(d.qvel());
                o.extend(
                    d.cfrc_ext()[1..]
                        .iter()
                        .flatten()
                        .map(|f| f.clamp(-1.0, 1.0)),
                );
            }
            Task::Humanoid => {
                o.extend_from_slice(&d.qpos()[2..]);
                o.extend_from_slice(d.qvel());
                o.extend(d.cinert()[1..].iter().flatten());
                o.extend(d.cvel()[1..].iter().flatten());
                o.extend_from_slice(&d.qfrc_actuator()[6..]);
                o.extend(d.cfrc_ext()[1..].iter().flatten());
            }
        }
        debug_assert_eq!(o.len(), self.spec.obs_dim);
        for (dst, src) in obs.iter_mut().zip(o.iter()) {
            *dst = *src as f32;
        }
    }

    /// The contact cost: Ant clips each force to [−1, 1] first, Humanoid caps the whole cost
    /// at 10; both over every body's `cfrc_ext`, the world's included.
    fn contact_cost(&self) -> f64 {
        let w = self.spec.contact_cost_weight;
        let forces = self.data.cfrc_ext().iter().flatten();
        let squares: Vec<f64> = match self.spec.task {
            Task::Ant => forces.map(|f| f.clamp(-1.0, 1.0).powi(2)).collect(),
            Task::Humanoid => forces.map(|f| f * f).collect(),
            _ => return 0.0,
        };
        let cost = w * numpy_sum(&squares);
        if self.spec.task == Task::Humanoid {
            cost.min(10.0)
        } else {
            cost
        }
    }
}

impl Env for MujocoEnv {
    fn id(&self) -> &str {
        self.spec.id
    }

    fn observation_space(&self) -> Space {
        Space::uniform_box(&[self.spec.obs_dim], f32::NEG_INFINITY, f32::INFINITY)
    }

    /// The actuators' control ranges (`actuator_ctrlrange`, as `_set_action_space`).
    fn action_space(&self) -> Space {
        let range = self.data.model().actuator_ctrlrange();
        Space::bounded_box(
            range.iter().map(|r| r[0] as f32).collect(),
            range.iter().map(|r| r[1] as f32).collect(),
        )
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = SmallRng::seed_from_u64(seed);
        }
        self.data.reset();
        let s = self.spec.reset_noise;
        let qpos: Vec<f64> = self
            .init_qpos
            .iter()
            .map(|q| q + self.rng.random_range(-s..s))
            .collect();
        let qvel: Vec<f64> = self
            .init_qvel
            .iter()
            .map(|v| match self.spec.velocity_noise {
                VelocityNoise::Uniform => v + self.rng.random_range(-s..s),
                VelocityNoise::Normal => {
                    let z: f64 = StandardNormal.sample(&mut self.rng);
                    v + s * z
                }
            })
            .collect();
        self.place(&qpos, &qvel);
        self.elapsed = 0;
        self.needs_reset = false;
        self.parts = RewardParts::default();
        self.write_observation(obs);
    }

    fn step(&mut self, action: Action<'_>, obs: &mut [f32]) -> Result<Step, EnvError> {
        if self.needs_reset {
            return Err(EnvError::NeedsReset { env_index: None });
        }
        let a = match action {
            Action::Continuous(a)
                if a.len() == self.spec.action_dim && a.iter().all(|x| x.is_finite()) =>
            {
                a
            }
            other => {
                return Err(EnvError::InvalidAction {
                    action: format!("{other:?}"),
                    space: self.action_space().to_string(),
                    env_index: None,
                })
            }
        };
        for (c, x) in self.data.ctrl_mut().iter_mut().zip(a) {
            *c = *x as f64;
        }
        let before = self.position;
        for _ in 0..self.spec.frame_skip {
            self.data.step();
        }
        self.data.rne_post_constraint();
        let after = self.tracked_position();
        self.position = after;
        let m = self.data.model().ffi();
        let dt = m.opt.timestep * self.spec.frame_skip as f64;
        let velocity = (after[0] - before[0]) / dt;
        let healthy = is_healthy(self.spec.task, self.data.qpos(), self.data.qvel());

        let ctrl = match self.spec.task {
            // Humanoid charges the control MuJoCo holds (f64); the others the float32 action,
            // squared, summed and weighted in float32 as NumPy 2 does for a float32 array.
            Task::Humanoid => {
                let squares: Vec<f64> = self.data.ctrl().iter().map(|c| c * c).collect();
                self.spec.ctrl_cost_weight * numpy_sum(&squares)
            }
            _ => {
                let squares: Vec<f32> = a.iter().map(|x| x * x).collect();
                ((self.spec.ctrl_cost_weight as f32) * numpy_sum(&squares)) as f64
            }
        };
        let forward = self.spec.forward_weight * velocity;
        let survive = if healthy {
            self.spec.healthy_reward
        } else {
            0.0
        };
        let contact = self.contact_cost();
        self.parts = RewardParts {
            forward,
            ctrl: -ctrl,
            contact: -contact,
            survive,
            x_velocity: velocity,
            x_position: self.data.qpos()[0],
        };
        // Grouped as Gymnasium groups it: (rewards) − (costs).
        let reward = (forward + survive) - (ctrl + contact);
        // HalfCheetah is always healthy, so it never terminates.
        let terminated = !healthy;
        self.elapsed += 1;
        let truncated = self.elapsed >= MAX_EPISODE_STEPS;
        self.needs_reset = terminated || truncated;
        self.write_observation(obs);
        Ok(Step {
            reward,
            terminated,
            truncated,
        })
    }

    fn step_info(&self) -> Vec<(&'static str, f64)> {
        let p = self.parts;
        let mut info = vec![("reward_forward", p.forward), ("reward_ctrl", p.ctrl)];
        if self.spec.contact_cost_weight > 0.0 {
            info.push(("reward_contact", p.contact));
        }
        if self.spec.healthy_reward > 0.0 {
            info.push(("reward_survive", p.survive));
        }
        info.extend([("x_velocity", p.x_velocity), ("x_position", p.x_position)]);
        info
    }

    /// The side view of [`super::render::side_view`], grey in RGB.
    fn render(&self) -> Option<Frame> {
        use super::render::{side_view, FRAME_HEIGHT, FRAME_WIDTH};
        let grey = side_view(self, FRAME_WIDTH, FRAME_HEIGHT);
        Some(Frame {
            width: FRAME_WIDTH,
            height: FRAME_HEIGHT,
            rgb: grey.iter().flat_map(|&g| [g, g, g]).collect(),
        })
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::json!({
            "physics": self.data.state(SAVED_STATE).to_vec(),
            "rng": self.rng,
            "elapsed": self.elapsed,
            "needs_reset": self.needs_reset,
            "position": self.position,
            "obs": self.obs64,
        })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        #[derive(serde::Deserialize)]
        struct Saved {
            physics: Vec<f64>,
            rng: SmallRng,
            elapsed: usize,
            needs_reset: bool,
            position: [f64; 2],
            obs: Vec<f64>,
        }
        let bad = |reason: String| EnvError::BadState {
            id: self.spec.id.to_string(),
            reason,
        };
        let saved: Saved = serde_json::from_value(state.clone()).map_err(|e| bad(e.to_string()))?;
        let want = self.data.model().state_size(SAVED_STATE);
        if saved.physics.len() != want || saved.obs.len() != self.spec.obs_dim {
            return Err(bad(format!(
                "{} physics values and {} observations, expected {want} and {}",
                saved.physics.len(),
                saved.obs.len(),
                self.spec.obs_dim
            )));
        }
        if saved.physics.iter().any(|x| !x.is_finite()) {
            return Err(bad("a physics value is not finite".into()));
        }
        self.data
            .set_state(&saved.physics, SAVED_STATE)
            .map_err(|e| bad(e.to_string()))?;
        // Derived quantities (contacts, body frames) follow the restored state; stepping
        // recomputes them anyway, and mj_forward writes no state variable.
        self.data.forward();
        self.rng = saved.rng;
        self.elapsed = saved.elapsed;
        self.needs_reset = saved.needs_reset;
        self.position = saved.position;
        self.obs64 = saved.obs;
        Ok(())
    }
}

/// `np.sum` of a contiguous array, in its order: pairwise summation with eight accumulators
/// over blocks of up to 128 values (NumPy's `pairwise_sum`), so the reward's cost terms round
/// as Gymnasium's do.
fn numpy_sum<T>(a: &[T]) -> T
where
    T: Copy + Default + std::ops::Add<Output = T>,
{
    let n = a.len();
    if n < 8 {
        a.iter().fold(T::default(), |s, &x| s + x)
    } else if n <= 128 {
        let mut r = [T::default(); 8];
        r.copy_from_slice(&a[..8]);
        let whole = n - n % 8;
        for block in a[8..whole].chunks_exact(8) {
            for (acc, &x) in r.iter_mut().zip(block) {
                *acc = *acc + x;
            }
        }
        let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &x in &a[whole..] {
            s = s + x;
        }
        s
    } else {
        let mut half = n / 2;
        half -= half % 8;
        numpy_sum(&a[..half]) + numpy_sum(&a[half..])
    }
}

#[cfg(test)]
mod tests {
    use super::numpy_sum;

    #[test]
    fn numpy_sum_adds_everything_once() {
        for n in [0usize, 1, 7, 8, 9, 17, 128, 129, 300] {
            let a: Vec<f64> = (0..n).map(|i| i as f64).collect();
            assert_eq!(
                numpy_sum(&a),
                (n * n.saturating_sub(1) / 2) as f64,
                "n = {n}"
            );
        }
    }
}
