//! The five Gymnasium v5 locomotion tasks as data: model file, frame skip, reset noise,
//! reward weights and health rules (gymnasium 1.4.0, `gymnasium/envs/mujoco/*_v5.py`, the
//! constructors' defaults). What each task computes from the physics is in `engine.rs`.

/// Which task.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Task {
    /// `half_cheetah_v5.py`: run forward, never terminates.
    HalfCheetah,
    /// `hopper_v5.py`: hop forward on one leg.
    Hopper,
    /// `walker2d_v5.py`: walk forward on two legs.
    Walker2d,
    /// `ant_v5.py`: a quadruped, contact forces in the observation.
    Ant,
    /// `humanoid_v5.py`: a 3-D biped, inertias, velocities, actuator and contact forces in the
    /// observation.
    Humanoid,
}

/// How the reset perturbs the velocities (positions always get uniform noise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VelocityNoise {
    /// `init_qvel + U(−scale, scale)`.
    Uniform,
    /// `init_qvel + scale · N(0, 1)`.
    Normal,
}

/// Everything about a task that is not physics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskSpec {
    /// Registered id.
    pub id: &'static str,
    /// Which task.
    pub task: Task,
    /// One line for `isorl envs list`.
    pub summary: &'static str,
    /// Model file in Gymnasium's `envs/mujoco/assets/`.
    pub xml: &'static str,
    /// MuJoCo steps per environment step.
    pub frame_skip: usize,
    /// Scale of the reset noise.
    pub reset_noise: f64,
    /// Distribution of the velocity noise.
    pub velocity_noise: VelocityNoise,
    /// Weight of the forward velocity in the reward.
    pub forward_weight: f64,
    /// Weight of the squared action (Humanoid: the squared control) in the cost.
    pub ctrl_cost_weight: f64,
    /// Weight of the squared contact forces in the cost (0 where the task has none).
    pub contact_cost_weight: f64,
    /// Reward for each step the body is healthy (0 where the task has no health rule).
    pub healthy_reward: f64,
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub action_dim: usize,
    /// Every actuator's control range is `[−action_bound, action_bound]`.
    pub action_bound: f32,
}

/// Gymnasium's `max_episode_steps` of every v5 locomotion task.
pub const MAX_EPISODE_STEPS: usize = 1000;

/// The registered tasks.
pub const TASKS: &[TaskSpec] = &[
    TaskSpec {
        id: "HalfCheetah-v5",
        task: Task::HalfCheetah,
        summary: "MuJoCo: a planar cheetah runs forward (Gymnasium v5)",
        xml: "half_cheetah.xml",
        frame_skip: 5,
        reset_noise: 0.1,
        velocity_noise: VelocityNoise::Normal,
        forward_weight: 1.0,
        ctrl_cost_weight: 0.1,
        contact_cost_weight: 0.0,
        healthy_reward: 0.0,
        obs_dim: 17,
        action_dim: 6,
        action_bound: 1.0,
    },
    TaskSpec {
        id: "Hopper-v5",
        task: Task::Hopper,
        summary: "MuJoCo: a one-legged hopper hops forward (Gymnasium v5)",
        xml: "hopper.xml",
        frame_skip: 4,
        reset_noise: 5e-3,
        velocity_noise: VelocityNoise::Uniform,
        forward_weight: 1.0,
        ctrl_cost_weight: 1e-3,
        contact_cost_weight: 0.0,
        healthy_reward: 1.0,
        obs_dim: 11,
        action_dim: 3,
        action_bound: 1.0,
    },
    TaskSpec {
        id: "Walker2d-v5",
        task: Task::Walker2d,
        summary: "MuJoCo: a planar biped walks forward (Gymnasium v5)",
        xml: "walker2d_v5.xml",
        frame_skip: 4,
        reset_noise: 5e-3,
        velocity_noise: VelocityNoise::Uniform,
        forward_weight: 1.0,
        ctrl_cost_weight: 1e-3,
        contact_cost_weight: 0.0,
        healthy_reward: 1.0,
        obs_dim: 17,
        action_dim: 6,
        action_bound: 1.0,
    },
    TaskSpec {
        id: "Ant-v5",
        task: Task::Ant,
        summary: "MuJoCo: a quadruped walks forward, contact forces observed (Gymnasium v5)",
        xml: "ant.xml",
        frame_skip: 5,
        reset_noise: 0.1,
        velocity_noise: VelocityNoise::Normal,
        forward_weight: 1.0,
        ctrl_cost_weight: 0.5,
        contact_cost_weight: 5e-4,
        healthy_reward: 1.0,
        obs_dim: 105,
        action_dim: 8,
        action_bound: 1.0,
    },
    TaskSpec {
        id: "Humanoid-v5",
        task: Task::Humanoid,
        summary: "MuJoCo: a 3-D humanoid walks forward (Gymnasium v5)",
        xml: "humanoid.xml",
        frame_skip: 5,
        reset_noise: 1e-2,
        velocity_noise: VelocityNoise::Uniform,
        forward_weight: 1.25,
        ctrl_cost_weight: 0.1,
        contact_cost_weight: 5e-7,
        healthy_reward: 5.0,
        obs_dim: 348,
        action_dim: 17,
        action_bound: 0.4,
    },
];

/// The task registered as `id`.
pub fn task_of_id(id: &str) -> Option<&'static TaskSpec> {
    TASKS.iter().find(|t| t.id == id)
}

/// Hopper's and Walker2d's health rule on `qpos[1]` (height) and `qpos[2]` (torso angle), and
/// Hopper's bound on the rest of the state: all strict inequalities, as Gymnasium writes them.
/// Ant and Humanoid test the height `qpos[2]` (Ant inclusively, and every state variable
/// finite). HalfCheetah is always healthy.
pub fn is_healthy(task: Task, qpos: &[f64], qvel: &[f64]) -> bool {
    let open = |x: f64, lo: f64, hi: f64| lo < x && x < hi;
    match task {
        Task::HalfCheetah => true,
        Task::Hopper => {
            let state_ok = qpos[2..]
                .iter()
                .chain(qvel)
                .all(|&x| open(x, -100.0, 100.0));
            state_ok && open(qpos[1], 0.7, f64::INFINITY) && open(qpos[2], -0.2, 0.2)
        }
        Task::Walker2d => open(qpos[1], 0.8, 2.0) && open(qpos[2], -1.0, 1.0),
        Task::Ant => {
            qpos.iter().chain(qvel).all(|x| x.is_finite()) && (0.2..=1.0).contains(&qpos[2])
        }
        Task::Humanoid => open(qpos[2], 1.0, 2.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_unique_and_found() {
        for t in TASKS {
            assert_eq!(task_of_id(t.id).unwrap().task, t.task);
        }
        assert!(task_of_id("Hopper-v4").is_none());
    }

    #[test]
    fn health_rules_follow_gymnasium_bounds() {
        // Hopper: the state bound excludes qpos[0..2] (x and height) only.
        let mut qpos = vec![0.0, 1.25, 0.0, 0.0, 0.0, 0.0];
        let qvel = vec![0.0; 6];
        assert!(is_healthy(Task::Hopper, &qpos, &qvel));
        qpos[2] = 0.2; // the angle bound is strict
        assert!(!is_healthy(Task::Hopper, &qpos, &qvel));
        qpos[2] = 0.0;
        qpos[1] = 0.7;
        assert!(!is_healthy(Task::Hopper, &qpos, &qvel));
        qpos[1] = 1.25;
        qpos[0] = 1e3; // x is not bounded
        assert!(is_healthy(Task::Hopper, &qpos, &qvel));
        qpos[3] = 100.0;
        assert!(!is_healthy(Task::Hopper, &qpos, &qvel));
        // Ant: the height bound is inclusive, and a NaN anywhere is unhealthy.
        let mut ant = vec![0.0; 15];
        ant[2] = 1.0;
        assert!(is_healthy(Task::Ant, &ant, &[0.0; 14]));
        ant[5] = f64::NAN;
        assert!(!is_healthy(Task::Ant, &ant, &[0.0; 14]));
        // Walker2d: 0.8 < height < 2.
        let w = [0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(!is_healthy(Task::Walker2d, &w, &[0.0; 9]));
    }
}
