//! Kron against kron-torch 0.3.3 itself: `scripts/record_kron.py` ran the package (torch,
//! eager) on small problems with fixed noise and recorded the parameters, preconditioner
//! factors and momenta after N steps, and which of 2 000 steps of the default schedule update
//! the preconditioner (`fixtures/kron-torch-0.3.3.json`). The same problems are replayed here:
//! parameters, gradient noise and probes from the script's SplitMix64 + Box–Muller stream,
//! the balancing coins from its list.

use isorl_agents::optim::kron::{Kron, KronConfig, KronNoise};
use isorl_agents::optim::{Optimizer, OptimizerConfig, OptimizerKind, OptimizerState};
use isorl_agents::params::{ParamLayout, ParamSlot};
use serde::Deserialize;

/// The script's `Stream`: SplitMix64, uniforms in (0, 1], Box–Muller pairs in f64, then f32.
struct Stream(u64);

impl Stream {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) + 1) as f64 * 2f64.powi(-53)
    }

    /// `n` normals; like the script, a pair at a time, the odd one's partner dropped.
    fn normals(&mut self, n: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(n + 1);
        while out.len() < n {
            let (u1, u2) = (self.uniform(), self.uniform());
            let r = (-2.0 * u1.ln()).sqrt();
            let a = 2.0 * std::f64::consts::PI * u2;
            out.push((r * a.cos()) as f32);
            out.push((r * a.sin()) as f32);
        }
        out.truncate(n);
        out
    }
}

struct Replay {
    probes: Stream,
    coins: Vec<f64>,
    next_coin: usize,
}

impl KronNoise for Replay {
    fn coin(&mut self) -> f64 {
        let c = self.coins[self.next_coin % self.coins.len()];
        self.next_coin += 1;
        c
    }

    fn probe(&mut self, out: &mut [f32]) {
        out.copy_from_slice(&self.probes.normals(out.len()));
    }
}

#[derive(Deserialize)]
struct Factor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    shapes: Vec<Vec<usize>>,
    steps: usize,
    lr: f64,
    weight_decay: f64,
    coins: Vec<f64>,
    seed: u64,
    update_probability: Option<f64>,
    params: Vec<Vec<f32>>,
    factors: Vec<Vec<Factor>>,
    momentum: Vec<Vec<f32>>,
}

#[derive(Deserialize)]
struct Record {
    cases: Vec<Case>,
    schedule_updates_2000: String,
}

fn record() -> Record {
    serde_json::from_str(include_str!("fixtures/kron-torch-0.3.3.json")).unwrap()
}

/// ‖a − b‖ / ‖b‖.
fn relative(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-300)).sqrt()
}

fn layout(shapes: &[Vec<usize>]) -> ParamLayout {
    let mut offset = 0;
    let slots = shapes
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let slot = ParamSlot {
                name: format!("p{i}"),
                shape: s.clone(),
                offset,
            };
            offset += s.iter().product::<usize>();
            slot
        })
        .collect();
    ParamLayout { slots }
}

fn replay(case: &Case) -> (Vec<f32>, OptimizerState) {
    let mut config = KronConfig {
        weight_decay: case.weight_decay,
        ..KronConfig::default()
    };
    if let Some(p) = case.update_probability {
        config.update_prob_max = p;
        config.update_prob_min = p;
    }
    let kron = Kron { beta1: 0.9, config };
    let layout = layout(&case.shapes);
    let mut state = kron.init(&layout);
    let mut stream = Stream(case.seed);
    let mut params = Vec::new();
    let mut targets = Vec::new();
    for s in &case.shapes {
        params.extend(stream.normals(s.iter().product()));
    }
    for s in &case.shapes {
        targets.extend(stream.normals(s.iter().product()));
    }
    let mut noise = Replay {
        probes: Stream(case.seed + 1000),
        coins: case.coins.clone(),
        next_coin: 0,
    };
    let mut grad_noise = Stream(case.seed + 2000);
    for _ in 0..case.steps {
        let mut grads = Vec::with_capacity(params.len());
        let mut at = 0;
        for s in &case.shapes {
            let n: usize = s.iter().product();
            let eps = grad_noise.normals(n);
            for (k, e) in eps.iter().enumerate() {
                grads.push((params[at + k] - targets[at + k]) + 0.1f32 * e);
            }
            at += n;
        }
        kron.step_with(&mut state, &mut params, &grads, case.lr, &mut noise);
    }
    (params, state)
}

#[test]
fn kron_agrees_with_kron_torch_to_1e_5_relative() {
    let record = record();
    assert_eq!(record.cases.len(), 4);
    for case in &record.cases {
        let (params, state) = replay(case);
        let mut at = 0;
        let mut t = 1; // after the update counter
        for (i, shape) in case.shapes.iter().enumerate() {
            let n: usize = shape.iter().product();
            let name = format!("{} p{i} {shape:?}", case.name);
            let err = relative(&params[at..at + n], &case.params[i]);
            assert!(err < 1e-5, "{name}: parameters differ by {err:e}");
            at += n;
            let momentum = &state.tensors[t];
            assert_eq!(momentum.shape, *shape, "{name}");
            if !case.momentum[i].is_empty() {
                let err = relative(&momentum.data, &case.momentum[i]);
                assert!(err < 1e-5, "{name}: momentum differs by {err:e}");
            }
            for (k, f) in case.factors[i].iter().enumerate() {
                let q = &state.tensors[t + 1 + k];
                assert_eq!(q.shape, f.shape, "{name}: factor {k}'s shape");
                let err = relative(&q.data, &f.data);
                assert!(err < 1e-5, "{name}: factor {k} differs by {err:e}");
            }
            t += 1 + case.factors[i].len();
        }
        assert_eq!(t, state.tensors.len(), "{}", case.name);
    }
}

/// The fits moved the factors away from their initial identity (scale 1): the comparison above
/// checks the preconditioner's arithmetic, not only the momentum's.
#[test]
fn the_recorded_factors_are_far_from_their_initial_values() {
    for case in &record().cases {
        for factors in &case.factors {
            for f in factors {
                let d = f.shape[0];
                let init: Vec<f32> = if f.shape.len() == 2 {
                    (0..d * d)
                        .map(|k| if k / d == k % d { 1.0 } else { 0.0 })
                        .collect()
                } else {
                    vec![1.0; d]
                };
                assert!(
                    relative(&f.data, &init) > 1e-3,
                    "{}: a factor {:?} barely moved",
                    case.name,
                    f.shape
                );
            }
        }
    }
}

#[test]
fn the_schedule_updates_on_the_same_steps_as_the_package_over_2000_steps() {
    let record = record();
    let kron = Kron {
        beta1: 0.9,
        config: KronConfig::default(),
    };
    let layout = layout(&[vec![2, 2]]);
    let mut state = kron.init(&layout);
    let mut params = vec![0.0f32; 4];
    let mut updates = String::new();
    /// Counts probes: one per parameter on an update step.
    struct Count(usize);
    impl KronNoise for Count {
        fn coin(&mut self) -> f64 {
            0.5
        }
        fn probe(&mut self, out: &mut [f32]) {
            self.0 += 1;
            out.fill(0.0);
        }
    }
    let mut count = Count(0);
    for _ in 0..2000 {
        let before = count.0;
        kron.step_with(&mut state, &mut params, &[1.0; 4], 1e-3, &mut count);
        updates.push(if count.0 > before { '1' } else { '0' });
    }
    assert_eq!(updates, record.schedule_updates_2000);
    let total = updates.matches('1').count();
    assert!(total > 500 && total < 2000, "{total}");
}

/// Through the config (`optimizer.kind = "kron"`): seeded draws, so a run resumed from a saved
/// state continues bit for bit, and another seed draws other probes.
#[test]
fn a_kron_state_restored_mid_run_continues_bit_for_bit() {
    let cfg = OptimizerConfig {
        kind: OptimizerKind::Kron,
        ..OptimizerConfig::default()
    };
    let layout = layout(&[vec![6, 4], vec![4]]);
    let grads = |step: usize, p: &[f32]| -> Vec<f32> {
        p.iter()
            .enumerate()
            .map(|(i, v)| v - ((i * 7 + step * 3) % 11) as f32 * 0.1)
            .collect()
    };
    let run = |seed: u64, stop_at: Option<usize>| -> Vec<f32> {
        let mut state = cfg.init(&layout, seed);
        let mut p = vec![0.3f32; 28];
        for step in 0..40 {
            if Some(step) == stop_at {
                // A checkpoint: step and tensors saved, the rest rebuilt by the new run.
                let (saved_step, saved) = (state.step, state.tensors.clone());
                state = cfg.init(&layout, seed);
                state.restore(saved_step, saved).unwrap();
            }
            let g = grads(step, &p);
            cfg.step(&mut state, &mut p, &g, 3e-3);
        }
        p
    };
    let whole = run(5, None);
    assert_eq!(whole, run(5, Some(17)));
    assert_ne!(whole, run(6, None));
    assert!(whole.iter().all(|v| v.is_finite()));
}
