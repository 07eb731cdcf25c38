//! `isorl envs play ENV`: a MinAtar game in the terminal, one frame per key press, so a person
//! can check that it plays as it should.

use std::io::{stdout, Write};

use anyhow::{anyhow, bail, Result};
use crossterm::event::{read, Event, KeyCode, KeyEventKind};
use crossterm::{cursor, execute, queue, style, terminal};
use isorl_envs::{make, Action, Env};

/// Restores the terminal however `play` ends.
struct RawMode;

impl RawMode {
    fn enter() -> Result<Self> {
        terminal::enable_raw_mode()?;
        execute!(stdout(), terminal::EnterAlternateScreen, cursor::Hide)?;
        Ok(RawMode)
    }
}

impl Drop for RawMode {
    fn drop(&mut self) {
        let _ = execute!(stdout(), cursor::Show, terminal::LeaveAlternateScreen);
        let _ = terminal::disable_raw_mode();
    }
}

/// One glyph per channel, in the order games list them; the first channel set in a cell wins.
fn glyph(name: &str) -> char {
    match name {
        "paddle" | "cannon" | "player" | "chicken" | "sub_front" => '@',
        "sub_back" => 'o',
        "ball" => 'O',
        "brick" => '#',
        "gold" => '$',
        "enemy" | "alien" | "enemy_fish" => 'X',
        "enemy_sub" => 'S',
        "car" => '=',
        "diver" => 'd',
        "friendly_bullet" => '|',
        "enemy_bullet" => '!',
        "oxygen_gauge" => '~',
        "diver_gauge" => '+',
        "alien_left" => '<',
        "alien_right" => '>',
        _ => '.',
    }
}

/// The grid as text lines, `[y][x][c]` observation of `channels` names.
pub fn render(obs: &[f32], channels: &[&str]) -> Vec<String> {
    let c = channels.len();
    (0..10)
        .map(|y| {
            (0..10)
                .map(|x| {
                    let set: Vec<usize> = (0..c)
                        .filter(|&k| obs[(y * 10 + x) * c + k] > 0.5)
                        .collect();
                    // Objects before trails and direction markers: those draw only when alone.
                    let pick = set
                        .iter()
                        .copied()
                        .find(|&k| !matches!(glyph(channels[k]), '.' | '<' | '>'))
                        .or(set.first().copied());
                    match pick {
                        Some(k) => glyph(channels[k]),
                        None => ' ',
                    }
                })
                .flat_map(|ch| [ch, ' '])
                .collect()
        })
        .collect()
}

fn key_action(code: KeyCode) -> Option<&'static str> {
    Some(match code {
        KeyCode::Left | KeyCode::Char('a') => "left",
        KeyCode::Right | KeyCode::Char('d') => "right",
        KeyCode::Up | KeyCode::Char('w') => "up",
        KeyCode::Down | KeyCode::Char('s') => "down",
        KeyCode::Char(' ') | KeyCode::Char('f') => "fire",
        KeyCode::Char('.') | KeyCode::Char('n') | KeyCode::Enter => "noop",
        _ => return None,
    })
}

pub fn run(id: &str, seed: u64) -> Result<()> {
    let mut env: Box<dyn Env> = make(id)?;
    let channels = env.channel_names();
    if channels.is_empty() {
        bail!("'{id}' has no grid to show; `isorl envs play` plays the MinAtar games (e.g. MinAtar/Breakout)");
    }
    let actions = env.action_names();
    let mut obs = vec![0f32; env.observation_space().flat_size()];
    env.reset(Some(seed), &mut obs);
    let _raw = RawMode::enter()?;
    let (mut steps, mut total, mut done, mut episode) = (0usize, 0.0f64, false, 1usize);
    let mut message = String::new();
    loop {
        let mut out = stdout();
        queue!(
            out,
            terminal::Clear(terminal::ClearType::All),
            cursor::MoveTo(0, 0)
        )?;
        let mut lines = vec![
            format!("{id}  episode {episode}  step {steps}  return {total}"),
            "+".to_string() + &"-".repeat(20) + "+",
        ];
        lines.extend(
            render(&obs, &channels)
                .into_iter()
                .map(|l| format!("|{l}|")),
        );
        lines.push("+".to_string() + &"-".repeat(20) + "+");
        lines.push(format!("actions: {}", actions.join(", ")));
        lines.push("keys: arrows/wasd move, space fire, . wait, r restart, q quit".into());
        lines.push(message.clone());
        for (row, line) in lines.iter().enumerate() {
            queue!(out, cursor::MoveTo(0, row as u16), style::Print(line))?;
        }
        out.flush()?;
        let Event::Key(key) = read()? else { continue };
        if key.kind != KeyEventKind::Press {
            continue;
        }
        match key.code {
            KeyCode::Char('q') | KeyCode::Esc => break,
            KeyCode::Char('r') => {
                env.reset(None, &mut obs);
                (steps, total, done, message) = (0, 0.0, false, String::new());
                episode += 1;
            }
            code if !done => {
                let Some(name) = key_action(code) else {
                    continue;
                };
                let Some(index) = actions.iter().position(|a| *a == name) else {
                    message = format!("'{name}' is not in this game's action set");
                    continue;
                };
                let step = env
                    .step(Action::Discrete(index), &mut obs)
                    .map_err(|e| anyhow!(e))?;
                steps += 1;
                total += step.reward;
                done = step.terminated || step.truncated;
                message = match (step.terminated, step.truncated, step.reward) {
                    (true, _, _) => "game over — r to restart, q to quit".into(),
                    (_, true, _) => "time limit reached — r to restart, q to quit".into(),
                    (_, _, r) if r != 0.0 => format!("reward {r}"),
                    _ => String::new(),
                };
            }
            _ => {}
        }
    }
    Ok(())
}

/// `isorl envs play <Game>-v5`: `steps` agent steps of uniform random play with the training
/// preprocessing, the newest 84 × 84 frame of each observation drawn into a PNG strip (eight a
/// row, at twice the size), and the last frame printed in the terminal as shades.
pub fn atari_strip(
    id: &str,
    seed: u64,
    steps: usize,
    png: Option<std::path::PathBuf>,
) -> Result<()> {
    use isorl_envs::atari::{self, preprocess::FRAME_SIZE, AtariOptions};
    use rand::{rngs::SmallRng, RngExt, SeedableRng};
    if steps == 0 {
        bail!("--steps must be at least 1");
    }
    let mut env = atari::make_env(id, &AtariOptions::default())?;
    let n = env.action_codes().len();
    let len = env.observation_len();
    let frame = FRAME_SIZE * FRAME_SIZE;
    let mut obs = vec![0u8; len];
    let mut rng = SmallRng::seed_from_u64(seed);
    env.reset_frames(Some(seed), &mut obs);
    let mut frames: Vec<Vec<u8>> = vec![obs[len - frame..].to_vec()];
    let mut total = 0.0;
    for _ in 1..steps {
        let s = env.step_frames(rng.random_range(0..n), &mut obs)?;
        total += s.raw_reward;
        frames.push(obs[len - frame..].to_vec());
        if s.terminated || s.truncated {
            env.reset_frames(None, &mut obs);
        }
    }
    let path = png.unwrap_or_else(|| format!("{id}-frames.png").into());
    let refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
    isorl_lab::plot::gray_strip(&path, &refs, FRAME_SIZE, FRAME_SIZE, 8, 2)
        .map_err(|e| anyhow!(e))?;
    // The last frame as text: 42 × 21 cells of 2 × 4 pixels, darkest to brightest.
    const SHADES: &[u8] = b" .:-=+*#%@";
    let last = frames.last().expect("at least one frame");
    for cy in 0..FRAME_SIZE / 4 {
        let line: String = (0..FRAME_SIZE / 2)
            .map(|cx| {
                let mut sum = 0u32;
                for y in 0..4 {
                    for x in 0..2 {
                        sum += last[(cy * 4 + y) * FRAME_SIZE + cx * 2 + x] as u32;
                    }
                }
                SHADES[(sum / 8) as usize * (SHADES.len() - 1) / 255] as char
            })
            .collect();
        println!("{line}");
    }
    println!(
        "{id}: {steps} preprocessed frames (random actions, seed {seed}, raw reward {total}) written to {}",
        path.display()
    );
    Ok(())
}

/// `isorl envs play <MuJoCo task>`: random actions for `steps` steps, each state drawn from the
/// side (`isorl_envs::mujoco::render`) into one PNG strip.
#[cfg(feature = "mujoco")]
pub fn mujoco_strip(
    id: &str,
    seed: u64,
    steps: usize,
    png: Option<std::path::PathBuf>,
) -> Result<()> {
    use isorl_envs::mujoco::{render::side_view, task_of_id, MujocoEnv};
    use isorl_envs::{Action, Env, Space};
    use rand::{rngs::SmallRng, RngExt, SeedableRng};
    const W: usize = 160;
    const H: usize = 120;
    if steps == 0 {
        bail!("--steps must be at least 1");
    }
    let spec = task_of_id(id).ok_or_else(|| anyhow!("{id} is no MuJoCo task"))?;
    let mut env = MujocoEnv::new(spec)?;
    let Space::Box { low, high, .. } = env.action_space() else {
        bail!("{id} has no box action space");
    };
    let mut rng = SmallRng::seed_from_u64(seed);
    let mut obs = vec![0f32; spec.obs_dim];
    env.reset(Some(seed), &mut obs);
    let mut frames = vec![side_view(&env, W, H)];
    let (mut total, mut episodes) = (0.0, 0);
    for _ in 1..steps {
        let a: Vec<f32> = low
            .iter()
            .zip(&high)
            .map(|(l, h)| rng.random_range(*l..*h))
            .collect();
        let s = env.step(Action::Continuous(&a), &mut obs)?;
        total += s.reward;
        frames.push(side_view(&env, W, H));
        if s.terminated || s.truncated {
            episodes += 1;
            env.reset(None, &mut obs);
        }
    }
    let path = png.unwrap_or_else(|| format!("{id}-frames.png").into());
    let refs: Vec<&[u8]> = frames.iter().map(|f| f.as_slice()).collect();
    isorl_lab::plot::gray_strip(&path, &refs, H, W, 8, 2).map_err(|e| anyhow!(e))?;
    println!(
        "{id}: {steps} frames of random play (seed {seed}, reward {total:.2}, {episodes} episodes \
         ended) drawn from the side into {}",
        path.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn breakout_renders_its_start_position() {
        let mut env = make("MinAtar/Breakout").unwrap();
        let mut obs = vec![0f32; 400];
        env.reset(Some(0), &mut obs);
        let lines = render(&obs, &env.channel_names());
        assert_eq!(lines.len(), 10, "{lines:?}");
        eprintln!("{lines:#?}");
        assert_eq!(lines[1].trim(), "# # # # # # # # # #");
        assert_eq!(
            lines[9].chars().nth(8),
            Some('@'),
            "paddle at column 4: {:?}",
            lines[9]
        );
        assert!(lines[3].contains('O'), "ball on row 3: {:?}", lines[3]);
    }
}
