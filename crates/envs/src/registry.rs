//! Environments by id, as Gymnasium's `gym.make`.

use crate::atari::{self, AtariOptions};
use crate::classic::{Acrobot, CartPole, Classic, MountainCar, Pendulum};
use crate::env::Env;
use crate::error::EnvError;
use crate::minatar::{Asterix, Breakout, Freeway, MinAtar, Seaquest, Setting, SpaceInvaders};
use crate::mujoco;
use crate::vec_env::{SyncVecEnv, VecEnv};

/// One registered environment.
pub struct EnvSpec {
    /// Its id.
    pub id: &'static str,
    /// What it is, one line.
    pub summary: &'static str,
    /// Builds a fresh instance.
    pub make: fn() -> Box<dyn Env>,
}

/// Every environment isorl ships.
pub const REGISTRY: &[EnvSpec] = &[
    EnvSpec {
        id: "CartPole-v1",
        summary: "balance a pole on a cart (Gymnasium)",
        make: || Box::new(Classic::new(CartPole)),
    },
    EnvSpec {
        id: "Acrobot-v1",
        summary: "swing a two-link arm above the bar (Gymnasium)",
        make: || Box::new(Classic::new(Acrobot)),
    },
    EnvSpec {
        id: "MountainCar-v0",
        summary: "drive an under-powered car up a hill (Gymnasium)",
        make: || Box::new(Classic::new(MountainCar)),
    },
    EnvSpec {
        id: "Pendulum-v1",
        summary: "swing up a pendulum, continuous torque (Gymnasium)",
        make: || Box::new(Classic::new(Pendulum)),
    },
    EnvSpec {
        id: "MinAtar/Breakout",
        summary: "MinAtar Breakout, minatar's rules: 6 actions, sticky 0.1",
        make: || Box::new(MinAtar::<Breakout>::new(Setting::Original)),
    },
    EnvSpec {
        id: "Breakout-MinAtar",
        summary: "MinAtar Breakout, gymnax's variant: 3 actions, 1000-step cap",
        make: || Box::new(MinAtar::<Breakout>::new(Setting::Gymnax)),
    },
    EnvSpec {
        id: "MinAtar/Asterix",
        summary: "MinAtar Asterix, minatar's rules: 6 actions, sticky 0.1",
        make: || Box::new(MinAtar::<Asterix>::new(Setting::Original)),
    },
    EnvSpec {
        id: "Asterix-MinAtar",
        summary: "MinAtar Asterix, gymnax's variant: 5 actions, 1000-step cap",
        make: || Box::new(MinAtar::<Asterix>::new(Setting::Gymnax)),
    },
    EnvSpec {
        id: "MinAtar/Freeway",
        summary: "MinAtar Freeway, minatar's rules: 6 actions, sticky 0.1",
        make: || Box::new(MinAtar::<Freeway>::new(Setting::Original)),
    },
    EnvSpec {
        id: "Freeway-MinAtar",
        summary: "MinAtar Freeway, gymnax's variant: 3 actions, 2500-step cap",
        make: || Box::new(MinAtar::<Freeway>::new(Setting::Gymnax)),
    },
    EnvSpec {
        id: "MinAtar/SpaceInvaders",
        summary: "MinAtar SpaceInvaders, minatar's rules: 6 actions, sticky 0.1",
        make: || Box::new(MinAtar::<SpaceInvaders>::new(Setting::Original)),
    },
    EnvSpec {
        id: "SpaceInvaders-MinAtar",
        summary: "MinAtar SpaceInvaders, gymnax's variant: 4 actions, 1000-step cap",
        make: || Box::new(MinAtar::<SpaceInvaders>::new(Setting::Gymnax)),
    },
    EnvSpec {
        id: "MinAtar/Seaquest",
        summary: "MinAtar Seaquest, minatar's rules: 6 actions, sticky 0.1",
        make: || Box::new(MinAtar::<Seaquest>::new(Setting::Original)),
    },
    EnvSpec {
        id: "Seaquest-MinAtar",
        summary: "MinAtar Seaquest, gymnax's variant: 6 actions, 1000-step cap",
        make: || Box::new(MinAtar::<Seaquest>::new(Setting::Gymnax)),
    },
];

/// Makes the environment registered as `id`; an unknown id lists the close matches. Atari
/// ids (`Breakout-v5`) get the default (training) preprocessing, [`AtariOptions`].
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    if let Some(made) = mujoco::make_env(id) {
        return made;
    }
    if atari::games::looks_atari(id) {
        return Ok(Box::new(atari::make_env(id, &AtariOptions::default())?));
    }
    REGISTRY
        .iter()
        .find(|s| s.id == id)
        .map(|s| (s.make)())
        .ok_or_else(|| EnvError::UnknownId {
            id: id.to_string(),
            close: close_matches(id),
        })
}

/// `n` environments of `id` stepped as one: an [`atari::AtariVecEnv`] on worker threads for
/// Atari ids (with `atari` options), a [`SyncVecEnv`] for the rest.
pub fn make_vec(id: &str, n: usize, atari: &AtariOptions) -> Result<Box<dyn VecEnv>, EnvError> {
    if n == 0 || n > MAX_VEC_ENVS {
        return Err(EnvError::BadOptions {
            id: id.to_string(),
            reason: format!("{n} environments: a vector env holds 1 to {MAX_VEC_ENVS}"),
        });
    }
    if atari::games::looks_atari(id) {
        return atari::make_vec(id, n, atari);
    }
    make(id)?;
    let id = id.to_string();
    Ok(Box::new(SyncVecEnv::new(n, move || {
        make(&id).expect("made once above")
    })))
}

/// The most environments one vector env steps (each keeps its observation buffers; far above
/// any real run, low enough that a typo is refused instead of aborting on memory).
pub const MAX_VEC_ENVS: usize = 65_536;

/// Registered ids within a small edit distance of `id` (case-insensitive), closest first.
pub fn close_matches(id: &str) -> Vec<String> {
    let want = id.to_ascii_lowercase();
    let ids = REGISTRY
        .iter()
        .map(|s| s.id)
        .chain(mujoco::TASKS.iter().map(|t| t.id));
    let mut scored: Vec<(usize, &str)> = ids
        .map(|id| {
            let have = id.to_ascii_lowercase();
            let d = levenshtein(&want, &have);
            // A shared stem ("cartpole" in "CartPole-v0") counts as close too.
            let stem = have.split('-').next().unwrap_or("");
            let d = if !stem.is_empty() && want.contains(stem) {
                d.min(2)
            } else {
                d
            };
            (d, id)
        })
        .filter(|(d, id)| *d <= 3.max(id.len() / 3))
        .collect();
    scored.sort();
    scored
        .into_iter()
        .map(|(_, id)| id.to_string())
        .take(3)
        .collect()
}

fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(ca != *cb))
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_ids_list_close_matches() {
        let err = make("CartPole-v0").err().unwrap().to_string();
        assert!(err.contains("did you mean CartPole-v1"), "{err}");
        let err = make("cartpol-v1").err().unwrap().to_string();
        assert!(err.contains("CartPole-v1"), "{err}");
        let err = make("Zork").err().unwrap().to_string();
        assert!(err.contains("isorl envs list"), "{err}");
        assert!(make("Pendulum-v1").is_ok());
        let err = make("Hopper-v4").err().unwrap().to_string();
        assert!(err.contains("Hopper-v5"), "{err}");
        if !mujoco::ENABLED {
            let err = make("Hopper-v5").err().unwrap().to_string();
            assert!(err.contains("--features mujoco"), "{err}");
        }
    }
}
