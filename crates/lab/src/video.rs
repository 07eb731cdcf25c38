//! Videos of the greedy policy: evaluation episodes drawn frame by frame from the observations
//! the policy acted on, written as one animated GIF (the `gif` crate: pure Rust, a global
//! palette, no external tools).
//!
//! One frame per step of an episode — the observation the action was chosen on — so an
//! episode of length T gives T frames, episodes one after another. Under each frame a bar
//! says the episode, the step and the return so far. What is drawn:
//! - MinAtar: the 10 × 10 grid, each cell in the colour of the highest-numbered channel set
//!   there on black, the channels' colours sampled from matplotlib's `cubehelix` map as the
//!   `minatar` package's display does (minatar 1.0.15 `environment.py` lines 78-94 and
//!   `gui.py` lines 32-35, 66: seaborn's `color_palette("cubehelix", n)`, the highest channel
//!   index set in a cell wins);
//! - classic control: CartPole, Acrobot, MountainCar and Pendulum drawn as Gymnasium's
//!   `render_mode="rgb_array"` draws them (its `cartpole.py`, `acrobot.py`,
//!   `continuous_mountain_car.py` / `mountain_car.py`, `pendulum.py` renderers: the same
//!   geometry and colours, at half their size; Pendulum without its torque arrow), from the
//!   observation alone;
//! - Atari and MuJoCo: the environment's own picture of each step ([`isorl_envs::Env::render`]:
//!   the emulator's colour screen, 160 × 210, as Gymnasium's `render_mode="rgb_array"` gives
//!   it; MuJoCo's grey side view, 320 × 240), kept while the episode runs.
//!
//! Rendering reads observations the episodes produced anyway; it draws no random number and
//! changes nothing the policy or the environments see.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use plotters::prelude::*;

use isorl_envs::Frame;

use crate::plot::{init_fonts, FONT};

/// The observations of one episode, in order, and the reward after each.
#[derive(Debug, Clone, Default)]
pub struct EpisodeTrace {
    /// `observations[t]`: what the policy acted on at step t.
    pub observations: Vec<Vec<f32>>,
    /// `rewards[t]`: the reward of step t.
    pub rewards: Vec<f64>,
    /// `frames[t]`: the environment's picture at step t, where it draws itself (Atari,
    /// MuJoCo); empty elsewhere.
    pub frames: Vec<Frame>,
}

/// Frame rate and size of a video.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoOptions {
    /// Frames a second (0: the environment's own, as Gymnasium's `render_fps`).
    pub fps: u32,
    /// Size factor on the environment's frame (1 = its default size).
    pub scale: u32,
}

impl VideoOptions {
    /// The frame rate and scale in range, or the error naming the one that is not.
    pub fn check(&self) -> Result<(), String> {
        if self.scale == 0 || self.scale > 8 {
            return Err(format!("video scale {}: must be 1 to 8", self.scale));
        }
        if self.fps > 100 {
            return Err(format!(
                "video fps {}: at most 100 (a GIF counts in hundredths of a second)",
                self.fps
            ));
        }
        Ok(())
    }
}

impl Default for VideoOptions {
    fn default() -> Self {
        Self { fps: 0, scale: 1 }
    }
}

/// Height of the text bar under each frame, before scaling.
const BAR: u32 = 18;

/// How an environment's observations are drawn.
#[derive(Debug, Clone, PartialEq)]
pub enum Painter {
    /// A MinAtar grid of these channels.
    Minatar {
        channels: Vec<[u8; 3]>,
    },
    CartPole,
    Acrobot,
    MountainCar,
    Pendulum,
    /// The environment's own pictures of this size ([`isorl_envs::Env::render`]), shown at
    /// `fps`.
    Frames {
        width: u32,
        height: u32,
        fps: u32,
    },
}

/// matplotlib's `cubehelix` colour map at `x` ∈ [0, 1] (its defaults: start 0.5, rotation
/// −1.5, hue 1, gamma 1; Green 2011), as 8-bit RGB.
pub fn cubehelix(x: f64) -> [u8; 3] {
    let (start, rotation, hue) = (0.5, -1.5, 1.0);
    let phi = 2.0 * std::f64::consts::PI * (start / 3.0 + rotation * x);
    let a = hue * x * (1.0 - x) / 2.0;
    let (c, s) = (phi.cos(), phi.sin());
    let channel = |p: f64, q: f64| {
        let v = x + a * (p * c + q * s);
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    };
    [
        channel(-0.14861, 1.78277),
        channel(-0.29227, -0.90649),
        channel(1.97294, 0.0),
    ]
}

impl Painter {
    /// The painter of `env_id`, or an error naming what can be drawn.
    pub fn for_env(env_id: &str) -> Result<Self, String> {
        match env_id {
            "CartPole-v1" => return Ok(Painter::CartPole),
            "Acrobot-v1" => return Ok(Painter::Acrobot),
            "MountainCar-v0" | "MountainCarContinuous-v0" => return Ok(Painter::MountainCar),
            "Pendulum-v1" => return Ok(Painter::Pendulum),
            _ => {}
        }
        let env = isorl_envs::make(env_id).map_err(|e| e.to_string())?;
        if let Some(frame) = env.render() {
            // Atari in real time (60 frames a second, 4 a step); MuJoCo at HalfCheetah's and
            // Ant's real time (Gymnasium's render_fps 1 / dt = 20), slower than real time for
            // the tasks of shorter steps (browsers draw GIF delays under 20 ms as 100 ms).
            let fps = if isorl_envs::atari::games::looks_atari(env_id) {
                15
            } else {
                20
            };
            return Ok(Painter::Frames {
                width: frame.width as u32,
                height: frame.height as u32,
                fps,
            });
        }
        let names = env.channel_names();
        if names.is_empty() {
            return Err(format!(
                "{env_id}: videos are drawn for the MinAtar games, classic control \
                 (CartPole-v1, Acrobot-v1, MountainCar-v0, Pendulum-v1), Atari and MuJoCo"
            ));
        }
        // minatar's GUI: cubehelix of n channels, the ends of the map left out.
        let n = names.len();
        let channels = (0..n)
            .map(|k| cubehelix((k + 1) as f64 / (n + 1) as f64))
            .collect();
        Ok(Painter::Minatar { channels })
    }

    /// The frame's size in pixels, without the bar.
    pub fn size(&self) -> (u32, u32) {
        match self {
            Painter::Minatar { .. } => (160, 160),
            Painter::CartPole | Painter::MountainCar => (300, 200),
            Painter::Acrobot | Painter::Pendulum => (250, 250),
            Painter::Frames { width, height, .. } => (*width, *height),
        }
    }

    /// Gymnasium's `render_fps` (MinAtar: 10, a step a tenth of a second).
    pub fn fps(&self) -> u32 {
        match self {
            Painter::Minatar { .. } => 10,
            Painter::CartPole => 50,
            Painter::Acrobot => 15,
            Painter::MountainCar | Painter::Pendulum => 30,
            Painter::Frames { fps, .. } => *fps,
        }
    }

    /// Copies `frame`, `k` times enlarged, into the top of `rgb`, a `row_width`-pixel-wide
    /// RGB buffer (a [`Painter::Frames`] video's picture; a frame of another size is an error).
    fn blit(&self, frame: &Frame, rgb: &mut [u8], row_width: u32, k: u32) -> Result<(), String> {
        let (w, h) = self.size();
        if (frame.width as u32, frame.height as u32) != (w, h)
            || frame.rgb.len() != frame.width * frame.height * 3
        {
            return Err(format!(
                "a {} × {} frame in a {w} × {h} video",
                frame.width, frame.height
            ));
        }
        let (k, row_width) = (k as usize, row_width as usize);
        for y in 0..h as usize * k {
            let src = &frame.rgb[(y / k) * frame.width * 3..][..frame.width * 3];
            let dst = &mut rgb[y * row_width * 3..][..w as usize * k * 3];
            for (x, px) in dst.chunks_exact_mut(3).enumerate() {
                px.copy_from_slice(&src[(x / k) * 3..][..3]);
            }
        }
        Ok(())
    }

    /// Draws `obs` onto `area` (of [`Painter::size`] times `k`).
    fn draw<DB: DrawingBackend>(
        &self,
        obs: &[f32],
        area: &DrawingArea<DB, plotters::coord::Shift>,
        k: f64,
    ) -> Result<(), String> {
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        let (w, h) = self.size();
        let (w, h) = (w as f64 * k, h as f64 * k);
        let px = |x: f64, y: f64| (x.round() as i32, y.round() as i32);
        // Gymnasium draws with y up; the bitmap's y runs down.
        let up = |x: f64, y: f64| px(x, h - y);
        match self {
            Painter::Minatar { channels } => {
                area.fill(&BLACK).map_err(e)?;
                let c = channels.len();
                let cell = w / 10.0;
                for y in 0..10 {
                    for x in 0..10 {
                        let top = (0..c).rev().find(|&ch| obs[(y * 10 + x) * c + ch] > 0.5);
                        if let Some(ch) = top {
                            let [r, g, b] = channels[ch];
                            let (x0, y0) = (x as f64 * cell, y as f64 * cell);
                            area.draw(&Rectangle::new(
                                [px(x0, y0), px(x0 + cell, y0 + cell)],
                                RGBColor(r, g, b).filled(),
                            ))
                            .map_err(e)?;
                        }
                    }
                }
            }
            Painter::CartPole => {
                // cartpole.py: 600 × 400 at x_threshold 2.4, drawn here at half size.
                area.fill(&WHITE).map_err(e)?;
                let scale = w / 4.8;
                let (pole_w, pole_len) = (5.0 * k, scale * 1.0);
                let (cart_w, cart_h) = (25.0 * k, 15.0 * k);
                let cart_y = 50.0 * k;
                let cx = obs[0] as f64 * scale + w / 2.0;
                area.draw(&PathElement::new(
                    vec![up(0.0, cart_y), up(w, cart_y)],
                    BLACK.stroke_width(1),
                ))
                .map_err(e)?;
                area.draw(&Rectangle::new(
                    [
                        up(cx - cart_w / 2.0, cart_y + cart_h / 2.0),
                        up(cx + cart_w / 2.0, cart_y - cart_h / 2.0),
                    ],
                    BLACK.filled(),
                ))
                .map_err(e)?;
                let axle = cart_y + cart_h / 4.0;
                let theta = -(obs[2] as f64);
                let corners = [
                    (-pole_w / 2.0, -pole_w / 2.0),
                    (-pole_w / 2.0, pole_len - pole_w / 2.0),
                    (pole_w / 2.0, pole_len - pole_w / 2.0),
                    (pole_w / 2.0, -pole_w / 2.0),
                ];
                let pole: Vec<(i32, i32)> = corners
                    .iter()
                    .map(|&(x, y)| {
                        let (s, c) = theta.sin_cos();
                        up(cx + x * c - y * s, axle + x * s + y * c)
                    })
                    .collect();
                area.draw(&Polygon::new(pole, RGBColor(202, 152, 101).filled()))
                    .map_err(e)?;
                area.draw(&Circle::new(
                    up(cx, axle),
                    (pole_w / 2.0).round() as i32,
                    RGBColor(129, 132, 203).filled(),
                ))
                .map_err(e)?;
            }
            Painter::Acrobot => {
                // acrobot.py: 500 × 500 over ±2.2, links of 1, drawn at half size.
                area.fill(&WHITE).map_err(e)?;
                let scale = w / 4.4;
                let at = |x: f64, y: f64| up(w / 2.0 + x * scale, h / 2.0 + y * scale);
                let t1 = (obs[1] as f64).atan2(obs[0] as f64);
                let t2 = (obs[3] as f64).atan2(obs[2] as f64);
                let p1 = (t1.sin(), -t1.cos());
                let p2 = (p1.0 + (t1 + t2).sin(), p1.1 - (t1 + t2).cos());
                area.draw(&PathElement::new(
                    vec![at(-2.2, 1.0), at(2.2, 1.0)],
                    BLACK.stroke_width(1),
                ))
                .map_err(e)?;
                let width = (0.2 * scale).round() as u32;
                for (a, b) in [((0.0, 0.0), p1), (p1, p2)] {
                    area.draw(&PathElement::new(
                        vec![at(a.0, a.1), at(b.0, b.1)],
                        RGBColor(0, 204, 204).stroke_width(width.max(1)),
                    ))
                    .map_err(e)?;
                    area.draw(&Circle::new(
                        at(a.0, a.1),
                        (0.1 * scale).round() as i32,
                        RGBColor(204, 204, 0).filled(),
                    ))
                    .map_err(e)?;
                }
            }
            Painter::MountainCar => {
                // mountain_car.py: 600 × 400 over [−1.2, 0.6], height sin(3x)·0.45 + 0.55.
                area.fill(&WHITE).map_err(e)?;
                let (lo, hi) = (-1.2, 0.6);
                let scale = w / (hi - lo);
                let height = |x: f64| (3.0 * x).sin() * 0.45 + 0.55;
                let at = |x: f64, y: f64| up((x - lo) * scale, y * scale);
                let curve: Vec<(i32, i32)> = (0..=100)
                    .map(|i| {
                        let x = lo + (hi - lo) * i as f64 / 100.0;
                        at(x, height(x))
                    })
                    .collect();
                area.draw(&PathElement::new(curve, BLACK.stroke_width(1)))
                    .map_err(e)?;
                let goal = 0.5;
                let (fx, fy) = (at(goal, height(goal)), at(goal, height(goal) + 0.15));
                area.draw(&PathElement::new(vec![fx, fy], BLACK.stroke_width(1)))
                    .map_err(e)?;
                area.draw(&Polygon::new(
                    vec![
                        fy,
                        (fy.0 + (12.5 * k) as i32, fy.1 + (5.0 * k) as i32),
                        (fy.0, fy.1 + (10.0 * k) as i32),
                    ],
                    RGBColor(204, 204, 0).filled(),
                ))
                .map_err(e)?;
                let pos = obs[0] as f64;
                let angle = (3.0 * pos).cos();
                let clearance = 5.0 * k;
                let (car_w, car_h) = (20.0 * k, 10.0 * k);
                let base = ((pos - lo) * scale, height(pos) * scale + clearance);
                let corners = [
                    (-car_w / 2.0, 0.0),
                    (-car_w / 2.0, car_h),
                    (car_w / 2.0, car_h),
                    (car_w / 2.0, 0.0),
                ];
                let (s, c) = angle.sin_cos();
                let car: Vec<(i32, i32)> = corners
                    .iter()
                    .map(|&(x, y)| up(base.0 + x * c - y * s, base.1 + x * s + y * c))
                    .collect();
                area.draw(&Polygon::new(car, BLACK.filled())).map_err(e)?;
                for wx in [car_w / 4.0, -car_w / 4.0] {
                    let wheel = up(base.0 + wx * c, base.1 + wx * s);
                    area.draw(&Circle::new(
                        wheel,
                        (car_h / 2.5) as i32,
                        RGBColor(128, 128, 128).filled(),
                    ))
                    .map_err(e)?;
                }
            }
            Painter::Pendulum => {
                // pendulum.py: 500 × 500 over ±2.2, a rod of 1 from the axle, drawn at half size.
                area.fill(&WHITE).map_err(e)?;
                let scale = w / 4.4;
                let theta = (obs[1] as f64).atan2(obs[0] as f64);
                let centre = (w / 2.0, h / 2.0);
                // The rod is (1, 0) turned by θ + π/2: upright at θ = 0.
                let end = (
                    centre.0 - theta.sin() * scale,
                    centre.1 + theta.cos() * scale,
                );
                area.draw(&Circle::new(
                    up(centre.0, centre.1),
                    (0.1 * scale) as i32,
                    RGBColor(204, 77, 77).filled(),
                ))
                .map_err(e)?;
                area.draw(&PathElement::new(
                    vec![up(centre.0, centre.1), up(end.0, end.1)],
                    RGBColor(204, 77, 77).stroke_width(((0.2 * scale).round() as u32).max(1)),
                ))
                .map_err(e)?;
                area.draw(&Circle::new(
                    up(end.0, end.1),
                    (0.1 * scale) as i32,
                    RGBColor(204, 77, 77).filled(),
                ))
                .map_err(e)?;
                area.draw(&Circle::new(
                    up(centre.0, centre.1),
                    (0.05 * scale).max(1.0) as i32,
                    BLACK.filled(),
                ))
                .map_err(e)?;
            }
            // Copied into the buffer before plotters draws ([`Painter::blit`]).
            Painter::Frames { .. } => {}
        }
        Ok(())
    }
}

/// Grey levels of [`palette`] after its colour cube.
const GREYS: u32 = 40;

/// The index of `rgb` in [`palette`]: the nearest of 40 greys for a colour within 8 levels of
/// grey (MuJoCo's side view, Atari's walls), else the nearest corner of the 6 × 6 × 6 cube.
fn palette_index(r: u8, g: u8, b: u8) -> u8 {
    let (lo, hi) = (r.min(g).min(b), r.max(g).max(b));
    if hi - lo <= 8 {
        let v = (r as u32 + g as u32 + b as u32 + 1) / 3;
        return (216 + (v * (GREYS - 1) + 127) / 255) as u8;
    }
    let level = |c: u8| (c as u32 + 25) / 51;
    (level(r) * 36 + level(g) * 6 + level(b)) as u8
}

/// The video's palette, 256 RGB colours: a 6 × 6 × 6 cube (levels 0, 51, …, 255), then 40
/// greys from black to white.
fn palette() -> Vec<u8> {
    let mut p = Vec::with_capacity(768);
    for ri in 0..6u32 {
        for gi in 0..6u32 {
            for bi in 0..6u32 {
                p.extend([ri * 51, gi * 51, bi * 51].map(|c| c as u8));
            }
        }
    }
    for i in 0..GREYS {
        let v = (i * 255 / (GREYS - 1)) as u8;
        p.extend([v, v, v]);
    }
    p
}

/// Writes `episodes` as one animated GIF at `path`: one frame per step, episodes in order,
/// the bar under each naming the episode, the step and the return so far. Returns the
/// number of frames written.
pub fn write_gif(
    path: &Path,
    painter: &Painter,
    episodes: &[EpisodeTrace],
    options: VideoOptions,
) -> Result<usize, String> {
    options.check()?;
    let fps = if options.fps == 0 {
        painter.fps()
    } else {
        options.fps
    };
    init_fonts();
    let k = options.scale as f64;
    let (w, h) = painter.size();
    let (w, h, bar) = (w * options.scale, h * options.scale, BAR * options.scale);
    let (fw, fh) = (w, h + bar);
    let file = File::create(path).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let mut encoder = gif::Encoder::new(BufWriter::new(file), fw as u16, fh as u16, &palette())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    encoder
        .set_repeat(gif::Repeat::Infinite)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let delay = (100 / fps).max(1) as u16;
    let mut rgb = vec![0u8; (fw * fh * 3) as usize];
    let mut indices = vec![0u8; (fw * fh) as usize];
    let mut frames = 0;
    for (n, episode) in episodes.iter().enumerate() {
        let mut total = 0.0;
        if matches!(painter, Painter::Frames { .. })
            && episode.frames.len() != episode.observations.len()
        {
            return Err(format!(
                "episode {} has {} pictures for its {} steps",
                n + 1,
                episode.frames.len(),
                episode.observations.len()
            ));
        }
        for (t, obs) in episode.observations.iter().enumerate() {
            if let Some(picture) = episode.frames.get(t) {
                painter.blit(picture, &mut rgb, fw, options.scale)?;
            }
            {
                let root = BitMapBackend::with_buffer(&mut rgb, (fw, fh)).into_drawing_area();
                let (frame, strip) = root.split_vertically(h);
                painter.draw(obs, &frame, k)?;
                strip
                    .fill(&RGBColor(235, 235, 235))
                    .map_err(|e| e.to_string())?;
                let text = format!(
                    "episode {}/{}   step {}   return {}",
                    n + 1,
                    episodes.len(),
                    t,
                    short(total)
                );
                strip
                    .draw(&Text::new(
                        text,
                        (4 * options.scale as i32, 3 * options.scale as i32),
                        (FONT, 11.0 * k).into_font().color(&BLACK),
                    ))
                    .map_err(|e| e.to_string())?;
                root.present().map_err(|e| e.to_string())?;
            }
            for (i, px) in rgb.chunks_exact(3).enumerate() {
                indices[i] = palette_index(px[0], px[1], px[2]);
            }
            let mut frame =
                gif::Frame::from_indexed_pixels(fw as u16, fh as u16, indices.clone(), None);
            frame.delay = delay;
            encoder
                .write_frame(&frame)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            frames += 1;
            total += episode.rewards.get(t).copied().unwrap_or(0.0);
        }
    }
    Ok(frames)
}

/// A return as the bar shows it: whole numbers plainly, others to two decimals.
fn short(v: f64) -> String {
    if v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cubehelix_runs_from_black_to_white_through_matplotlibs_colours() {
        assert_eq!(cubehelix(0.0), [0, 0, 0]);
        assert_eq!(cubehelix(1.0), [255, 255, 255]);
        // matplotlib 3.11.2 `_cm.cubehelix()` at 0.5: (0.62751, 0.47498, 0.28642).
        assert_eq!(cubehelix(0.5), [160, 121, 73]);
        // seaborn 0.13.2 `color_palette("cubehelix", 4)`, minatar's colours for 4 channels.
        let Painter::Minatar { channels } = Painter::for_env("Breakout-MinAtar").unwrap() else {
            panic!("Breakout-MinAtar is a grid")
        };
        assert_eq!(
            channels,
            [
                [22, 61, 78],
                [84, 121, 47],
                [208, 126, 147],
                [193, 202, 243]
            ]
        );
    }

    #[test]
    fn a_gif_has_one_frame_per_step_of_every_episode() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("v.gif");
        let obs = vec![0.01f32, 0.0, 0.05, 0.0];
        let episodes = vec![
            EpisodeTrace {
                observations: vec![obs.clone(); 3],
                rewards: vec![1.0; 3],
                ..Default::default()
            },
            EpisodeTrace {
                observations: vec![obs; 2],
                rewards: vec![1.0; 2],
                ..Default::default()
            },
        ];
        let n = write_gif(
            &path,
            &Painter::CartPole,
            &episodes,
            VideoOptions::default(),
        )
        .unwrap();
        assert_eq!(n, 5);
        let mut decoder = gif::DecodeOptions::new();
        decoder.set_color_output(gif::ColorOutput::Indexed);
        let mut d = decoder.read_info(File::open(&path).unwrap()).unwrap();
        assert_eq!((d.width(), d.height()), (300, 200 + BAR as u16));
        let mut frames = 0;
        while let Some(f) = d.read_next_frame().unwrap() {
            assert_eq!(f.delay, 2);
            frames += 1;
        }
        assert_eq!(frames, 5);
        let err = write_gif(
            &path,
            &Painter::CartPole,
            &episodes,
            VideoOptions { fps: 0, scale: 0 },
        )
        .unwrap_err();
        assert!(err.contains("scale"), "{err}");
        assert!(Painter::for_env("Breakout-MinAtar").is_ok());
        let err = Painter::for_env("HalfCheetah-v5").unwrap_err();
        assert!(err.contains("MinAtar") || err.contains("mujoco"), "{err}");
    }

    #[test]
    fn an_environments_own_pictures_are_copied_pixel_for_pixel_and_enlarged() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("f.gif");
        let painter = Painter::Frames {
            width: 2,
            height: 3,
            fps: 20,
        };
        // Six pixels of palette colours: (255, 0, 0) red, (0, 255, 0) green, … (cube corners).
        let colours = [
            [255, 0, 0],
            [0, 255, 0],
            [0, 0, 255],
            [255, 255, 255],
            [0, 0, 0],
            [255, 255, 0],
        ];
        let picture = Frame {
            width: 2,
            height: 3,
            rgb: colours.concat(),
        };
        let episode = EpisodeTrace {
            observations: vec![vec![]; 2],
            rewards: vec![0.0; 2],
            frames: vec![picture.clone(); 2],
        };
        let options = VideoOptions { fps: 0, scale: 2 };
        let n = write_gif(&path, &painter, std::slice::from_ref(&episode), options).unwrap();
        assert_eq!(n, 2);
        let mut decoder = gif::DecodeOptions::new();
        decoder.set_color_output(gif::ColorOutput::RGBA);
        let mut d = decoder.read_info(File::open(&path).unwrap()).unwrap();
        let (w, h) = (d.width() as usize, d.height() as usize);
        assert_eq!((w, h), (4, 6 + 2 * BAR as usize));
        let f = d.read_next_frame().unwrap().unwrap();
        assert_eq!(f.delay, 5);
        for y in 0..6 {
            for x in 0..4 {
                let px = &f.buffer[(y * w + x) * 4..][..3];
                assert_eq!(px, colours[(y / 2) * 2 + x / 2], "pixel ({x}, {y})");
            }
        }
        // Greys keep their level to within 255 / 39 / 2, off-grey colours their hue.
        for v in [0u8, 7, 100, 142, 200, 255] {
            let i = palette_index(v, v, v) as usize;
            let p = &palette()[i * 3..][..3];
            assert!(p[0] == p[1] && p[1] == p[2], "{v}: {p:?}");
            assert!((p[0] as i32 - v as i32).abs() <= 4, "{v}: {p:?}");
        }
        let i = palette_index(200, 72, 72) as usize;
        assert_eq!(&palette()[i * 3..][..3], [204, 51, 51]);
        // Pictures missing, or of another size, are errors, not panics.
        let short = EpisodeTrace {
            frames: vec![picture],
            ..episode.clone()
        };
        let err = write_gif(&path, &painter, &[short], options).unwrap_err();
        assert!(err.contains("1 pictures for its 2 steps"), "{err}");
        let odd = EpisodeTrace {
            frames: vec![
                Frame {
                    width: 3,
                    height: 2,
                    rgb: vec![0; 18]
                };
                2
            ],
            ..episode
        };
        let err = write_gif(&path, &painter, &[odd], options).unwrap_err();
        assert!(err.contains("3 × 2 frame in a 2 × 3 video"), "{err}");
    }
}
