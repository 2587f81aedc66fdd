//! # uwdt-render — pictures of episodes
//!
//! Draws the roundabout top-down (road, lane markings, vehicles coloured by role, crashes
//! marked, a HUD with step, speed, action and reward) into palette images and encodes an
//! episode as an animated GIF. Pure Rust and headless: no display, no system fonts.

mod raster;

use raster::{Canvas, Color};
use std::sync::Arc;
use uwdt_policy::Policy;
use uwdt_sim::road::LineType;
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioError};
use uwdt_sim::vehicle::Role;
use uwdt_sim::{MetaAction, Observation, ObservationKind, RoadNetwork, World};

/// Rendering settings.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Pixels per metre.
    pub scale: f64,
    /// One image per simulation frame (15 fps) instead of per decision (2 fps).
    pub every_frame: bool,
    /// Text in the HUD's first line.
    pub title: String,
}

/// An encoded animation and what happened in it.
pub struct Rendered {
    pub bytes: Vec<u8>,
    pub frames: usize,
    pub steps: usize,
    pub crashed: bool,
    pub arrived: bool,
}

/// Why rendering failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("GIF encoding failed: {0}")]
    Gif(#[from] gif::EncodingError),
}

/// Half-width of the square view around the roundabout centre [m].
const VIEW: f64 = 80.0;
const HUD_H: usize = 36;

/// What the HUD line above the picture says.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Hud {
    pub step: usize,
    pub max_steps: usize,
    pub speed: f64,
    /// The last decision, if any.
    pub action: Option<MetaAction>,
    /// The last step's reward and the episode's sum so far.
    pub reward: f64,
    pub total: f64,
    pub crashed: bool,
    pub arrived: bool,
}

/// One picture as 8-bit RGB, row-major `height × width × 3`.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// Draws one picture of `world` (the roundabout and its vehicles, the HUD on top) at
/// `scale` pixels per metre: what a gymnasium `render()` returns.
pub fn rgb_frame(world: &World, scale: f64, title: &str, hud: &Hud) -> RgbImage {
    let c = draw(world, scale, title, hud);
    let palette = raster::palette();
    let mut rgb = Vec::with_capacity(c.pixels.len() * 3);
    for &p in &c.pixels {
        let k = 3 * p as usize;
        rgb.extend_from_slice(&palette[k..k + 3]);
    }
    RgbImage {
        width: c.width,
        height: c.height,
        rgb,
    }
}

fn role_color(r: Role) -> Color {
    match r {
        Role::Ego => Color::Ego,
        Role::Circulating => Color::Circulating,
        Role::Interacting => Color::Interacting,
        Role::Exiting => Color::Exiting,
    }
}

/// Draws one picture of the world.
fn draw(world: &World, scale: f64, title: &str, hud: &Hud) -> Canvas {
    let side = (2.0 * VIEW * scale).round() as usize;
    let mut c = Canvas::new(side, side + HUD_H, Color::Grass);
    let to_px = |p: [f64; 2]| [(p[0] + VIEW) * scale, (p[1] + VIEW) * scale + HUD_H as f64];
    let net = &world.net;
    // road surface
    for lane in &net.lanes {
        let n = (lane.length / 1.0).ceil().max(1.0) as usize;
        for k in 0..n {
            let (s0, s1) = (
                k as f64 * lane.length / n as f64,
                (k + 1) as f64 * lane.length / n as f64,
            );
            let h = lane.width / 2.0 + 0.05;
            let quad = [
                lane.position(s0, -h),
                lane.position(s1, -h),
                lane.position(s1, h),
                lane.position(s0, h),
            ]
            .map(to_px);
            c.fill_polygon(&quad, Color::Road);
        }
    }
    // markings
    for lane in &net.lanes {
        for (side, lt) in lane.line_types.iter().enumerate() {
            let r = if side == 0 {
                -lane.width / 2.0
            } else {
                lane.width / 2.0
            };
            let n = (lane.length / 0.5).ceil().max(1.0) as usize;
            for k in 0..n {
                let s0 = k as f64 * lane.length / n as f64;
                let s1 = (k + 1) as f64 * lane.length / n as f64;
                let on = match lt {
                    LineType::None => false,
                    LineType::Striped => (s0 / 3.0).floor() as i64 % 2 == 0,
                    LineType::Continuous | LineType::ContinuousLine => true,
                };
                if on {
                    c.line(
                        to_px(lane.position(s0, r)),
                        to_px(lane.position(s1, r)),
                        (0.15 * scale).max(1.0),
                        Color::Marking,
                    );
                }
            }
        }
    }
    // vehicles (ego last, on top)
    let mut order: Vec<usize> = (1..world.vehicles.len()).collect();
    order.push(0);
    for i in order {
        let v = &world.vehicles[i];
        let corners = uwdt_sim::collision::polygon(v.position, v.heading);
        let quad = [corners[0], corners[1], corners[2], corners[3]].map(to_px);
        c.fill_polygon(&quad, role_color(v.role));
        for k in 0..4 {
            c.line(quad[k], quad[(k + 1) % 4], 1.0, Color::Outline);
        }
        // nose mark shows the heading
        let nose = [
            v.position[0] + 2.0 * v.heading.cos(),
            v.position[1] + 2.0 * v.heading.sin(),
        ];
        c.line(to_px(v.position), to_px(nose), 1.0, Color::Outline);
        if v.crashed {
            let p = to_px(v.position);
            let r = 4.0 * scale;
            c.line(
                [p[0] - r, p[1] - r],
                [p[0] + r, p[1] + r],
                (0.4 * scale).max(2.0),
                Color::Crash,
            );
            c.line(
                [p[0] - r, p[1] + r],
                [p[0] + r, p[1] - r],
                (0.4 * scale).max(2.0),
                Color::Crash,
            );
        }
    }
    // HUD
    c.fill_rect(0, 0, side, HUD_H, Color::HudBg);
    c.text(4, 4, title, Color::HudText);
    let status = if hud.crashed {
        "CRASH"
    } else if hud.arrived {
        "EXIT REACHED"
    } else {
        ""
    };
    let line = format!(
        "step {:>2}/{}  v {:>5.2} m/s  {:<10}  r {:.2}  R {:.2}  {}",
        hud.step,
        hud.max_steps,
        hud.speed,
        hud.action.map_or("-", |a| a.name()),
        hud.reward,
        hud.total,
        status
    );
    c.text(
        4,
        20,
        &line,
        if hud.crashed {
            Color::Crash
        } else {
            Color::HudText
        },
    );
    c
}

/// Plays one episode of `policy` from scenario seed `seed` and encodes it as a GIF.
pub fn render_episode(
    config: &ScenarioConfig,
    net: &Arc<RoadNetwork>,
    policy: &mut dyn Policy,
    seed: u64,
    density: Option<Density>,
    opts: &RenderOptions,
) -> Result<Rendered, RenderError> {
    let mut world = config.sample(net, seed, density)?.world;
    policy.begin_episode(seed);
    let max_steps = world.config.max_decisions() as usize;
    let mut hud = Hud {
        step: 0,
        max_steps,
        speed: world.ego().speed,
        action: None,
        reward: 0.0,
        total: 0.0,
        crashed: false,
        arrived: world.arrived,
    };
    let mut images = vec![draw(&world, opts.scale, &opts.title, &hud)];
    let kind = policy.observation();
    loop {
        let obs = (kind != ObservationKind::None).then(|| Observation::of(kind, &world));
        let d = policy.decide(&world, obs.as_ref());
        hud.action = Some(d.action);
        hud.step += 1;
        let mut frames = Vec::new();
        let every = opts.every_frame;
        let r = world.step_observed(d.action, |w| {
            if every {
                frames.push(w.clone());
            }
        });
        hud.reward = r.reward;
        hud.total += r.reward;
        hud.speed = r.info.speed;
        hud.crashed = r.info.crashed;
        hud.arrived = r.info.arrived;
        if every {
            let n = frames.len();
            for (k, w) in frames.iter().enumerate() {
                if k + 1 < n {
                    images.push(draw(w, opts.scale, &opts.title, &hud));
                }
            }
        }
        images.push(draw(&world, opts.scale, &opts.title, &hud));
        if r.done() {
            break;
        }
    }
    let delay = if opts.every_frame { 7 } else { 50 }; // centiseconds
    let (w, h) = (images[0].width, images[0].height);
    let mut bytes = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut bytes, w as u16, h as u16, &raster::palette())?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        let last = images.len() - 1;
        for (k, img) in images.iter().enumerate() {
            let mut f =
                gif::Frame::from_indexed_pixels(w as u16, h as u16, img.pixels.clone(), None);
            f.delay = if k == last { 200 } else { delay };
            enc.write_frame(&f)?;
        }
    }
    Ok(Rendered {
        bytes,
        frames: images.len(),
        steps: hud.step,
        crashed: hud.crashed,
        arrived: hud.arrived,
    })
}
