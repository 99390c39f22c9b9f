//! Pictures of an episode: each step drawn from the stored state (positions, health, shields,
//! unit types) and messages, as RGBA pixels; no IO (`examples/render.rs` writes a PNG).
//!
//! A frame shows the 32 x 32 map at [`SCALE`] pixels per distance unit, north up: agents blue,
//! enemies red, flying units as rings; a bar above each unit for health (green) and one for
//! shields (cyan); a faint circle for each agent's sight; a yellow line from i to j for every
//! nonzero message m_ij sent at that step; the step number in the top-left corner.

use offcomm_wire::Episode;

use super::map::{Map, MAP_SIZE};
use super::{Layout, SmacConfig, DEFAULT_SIGHT};
use crate::EnvError;

/// Pixels per distance unit.
pub const SCALE: u32 = 12;
const FRAME: u32 = MAP_SIZE as u32 * SCALE;
const GAP: u32 = 4;

/// An RGBA image, row-major, 4 bytes per pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

type Rgba = [u8; 4];

impl Image {
    fn new(width: u32, height: u32, fill: Rgba) -> Image {
        let rgba = fill.iter().copied().cycle().take((width * height * 4) as usize).collect();
        Image { width, height, rgba }
    }

    /// Blends `c` (its alpha is the opacity) into pixel (x, y), if inside.
    fn put(&mut self, x: i64, y: i64, c: Rgba) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let k = ((y as u32 * self.width + x as u32) * 4) as usize;
        let a = c[3] as u32;
        for (px, &ch) in self.rgba[k..k + 3].iter_mut().zip(&c[..3]) {
            *px = ((ch as u32 * a + *px as u32 * (255 - a)) / 255) as u8;
        }
        self.rgba[k + 3] = 255;
    }

    fn rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: Rgba) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// A disc (`inner = 0`) or a ring between radii `inner` and `outer`, in pixels.
    fn disc(&mut self, cx: f32, cy: f32, outer: f32, inner: f32, c: Rgba) {
        let r = outer.ceil() as i64 + 1;
        let (ix, iy) = (cx as i64, cy as i64);
        for y in iy - r..=iy + r {
            for x in ix - r..=ix + r {
                let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - cy).powi(2)).sqrt();
                if d <= outer && d >= inner {
                    self.put(x, y, c);
                }
            }
        }
    }

    fn line(&mut self, (x0, y0): (f32, f32), (x1, y1): (f32, f32), c: Rgba) {
        let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as i64).max(1);
        for s in 0..=steps {
            let t = s as f32 / steps as f32;
            self.put((x0 + (x1 - x0) * t) as i64, (y0 + (y1 - y0) * t) as i64, c);
        }
    }

    /// Decimal digits in a 3 x 5 pixel font, `px` pixels per font pixel.
    fn number(&mut self, x: i64, y: i64, v: usize, px: i64, c: Rgba) {
        const DIGITS: [u16; 10] = [
            0b111_101_101_101_111,
            0b010_110_010_010_111,
            0b111_001_111_100_111,
            0b111_001_111_001_111,
            0b101_101_111_001_001,
            0b111_100_111_001_111,
            0b111_100_111_101_111,
            0b111_001_010_010_010,
            0b111_101_111_101_111,
            0b111_101_111_001_111,
        ];
        for (k, ch) in v.to_string().bytes().enumerate() {
            let g = DIGITS[(ch - b'0') as usize];
            for bit in 0..15 {
                if g >> (14 - bit) & 1 == 1 {
                    let (gx, gy) = (bit % 3, bit / 3);
                    self.rect(x + (k as i64 * 4 + gx) * px, y + gy * px, px, px, c);
                }
            }
        }
    }

    /// Copies `src` with its top-left corner at (x, y).
    fn blit(&mut self, src: &Image, x: u32, y: u32) {
        for row in 0..src.height {
            let from = (row * src.width * 4) as usize;
            let to = (((y + row) * self.width + x) * 4) as usize;
            self.rgba[to..to + (src.width * 4) as usize]
                .copy_from_slice(&src.rgba[from..from + (src.width * 4) as usize]);
        }
    }
}

/// What a frame needs to know about a map beyond its state vector.
pub struct Painter {
    map: Map,
    layout: Layout,
    comm_dim: usize,
    /// Per type: sight of an agent of that type.
    agent_sight: Vec<f32>,
}

impl Painter {
    pub fn new(cfg: &SmacConfig) -> Result<Painter, EnvError> {
        let map = cfg.resolve()?;
        let layout = Layout::new(&map, cfg.obs_own_pos);
        let agent_sight = (0..map.types.len())
            .map(|t| {
                if map.sight_edited[t] {
                    map.types[t].sight
                } else {
                    map.sight_range.unwrap_or(DEFAULT_SIGHT)
                }
            })
            .collect();
        Ok(Painter { map, layout, comm_dim: cfg.comm_dim as usize, agent_sight })
    }

    /// The unit type of a state block (its one-hot), or the map's only type.
    fn type_of(&self, hot: &[f32]) -> usize {
        hot.iter().position(|&v| v > 0.5).unwrap_or(0)
    }

    /// One frame from a state vector and, optionally, the messages sent at that step.
    pub fn frame(&self, state: &[f32], messages: Option<&[f32]>, step: usize) -> Image {
        let l = self.layout;
        let mut img = Image::new(FRAME, FRAME, [34, 40, 38, 255]);
        for k in (0..=MAP_SIZE as i64).step_by(4) {
            let p = k * SCALE as i64;
            img.rect(p, 0, 1, FRAME as i64, [60, 70, 66, 255]);
            img.rect(0, p, FRAME as i64, 1, [60, 70, 66, 255]);
        }
        let px = |x: f32, y: f32| {
            ((MAP_SIZE / 2.0 + MAP_SIZE * x) * SCALE as f32, (MAP_SIZE / 2.0 - MAP_SIZE * y) * SCALE as f32)
        };
        // (pixel centre, type, health, shield, ally)
        let mut units = Vec::new();
        let mut agent_at = vec![None; l.n_agents];
        for (i, f) in state[..l.n_agents * l.ally_state()].chunks_exact(l.ally_state()).enumerate() {
            if f[0] > 0.0 {
                let sh = if l.ally_shield { f[4] } else { 0.0 };
                let ty = self.type_of(&f[4 + l.ally_shield as usize..]);
                agent_at[i] = Some(px(f[2], f[3]));
                units.push((px(f[2], f[3]), ty, f[0], sh, true));
            }
        }
        for f in state[l.n_agents * l.ally_state()..].chunks_exact(l.enemy_state()) {
            if f[0] > 0.0 {
                let sh = if l.enemy_shield { f[3] } else { 0.0 };
                let ty = self.type_of(&f[3 + l.enemy_shield as usize..]);
                units.push((px(f[1], f[2]), ty, f[0], sh, false));
            }
        }
        for &((x, y), ty, _, _, ally) in &units {
            if ally {
                let r = self.agent_sight[ty] * SCALE as f32;
                img.disc(x, y, r, r - 1.0, [120, 170, 255, 90]);
            }
        }
        if let Some(m) = messages {
            let (n, c) = (l.n_agents, self.comm_dim);
            for i in 0..n {
                for j in 0..n {
                    let sent = m[(i * n + j) * c..][..c].iter().any(|&v| v != 0.0);
                    if let (true, true, Some(a), Some(b)) = (sent, i != j, agent_at[i], agent_at[j]) {
                        img.line(a, b, [250, 220, 60, 110]);
                    }
                }
            }
        }
        for &((x, y), ty, hp, sh, ally) in &units {
            let t = &self.map.types[ty];
            let r = (t.radius * SCALE as f32).max(3.0);
            let shade = (ty * 37 % 90) as u8;
            let c = if ally { [60 + shade, 120, 240, 255] } else { [235, 70 + shade, 60, 255] };
            if t.flying {
                img.disc(x, y, r, r - 3.0, c);
            } else {
                img.disc(x, y, r, 0.0, c);
            }
            let w = (2.0 * r) as i64;
            let (bx, by) = (x as i64 - w / 2, (y - r) as i64 - 5);
            img.rect(bx, by, w, 3, [150, 30, 30, 255]);
            img.rect(bx, by, (w as f32 * hp).round() as i64, 3, [60, 220, 80, 255]);
            if t.shield > 0.0 {
                img.rect(bx, by - 4, (w as f32 * sh).round() as i64, 3, [80, 220, 240, 255]);
            }
        }
        img.number(6, 6, step, 3, [240, 240, 240, 255]);
        img
    }

    /// Frames of steps `0, every, 2 * every, ..` (and the last) of a stored episode, in rows
    /// of `columns`.
    pub fn strip(&self, ep: &Episode, every: usize, columns: usize) -> Image {
        let (sd, n, c) = (self.layout.state_dim(), self.layout.n_agents, self.comm_dim);
        let t_max = ep.steps as usize;
        let mut steps: Vec<usize> = (0..=t_max).step_by(every.max(1)).collect();
        if steps.last() != Some(&t_max) {
            steps.push(t_max);
        }
        let cols = columns.clamp(1, steps.len()) as u32;
        let rows = (steps.len() as u32).div_ceil(cols);
        let mut out = Image::new(cols * (FRAME + GAP) + GAP, rows * (FRAME + GAP) + GAP, [10, 10, 10, 255]);
        for (k, &t) in steps.iter().enumerate() {
            let state = &ep.state[t * sd..(t + 1) * sd];
            let msgs = (t < t_max).then(|| &ep.messages[t * n * n * c..(t + 1) * n * n * c]);
            let f = self.frame(state, msgs, t);
            let (col, row) = (k as u32 % cols, k as u32 / cols);
            out.blit(&f, GAP + col * (FRAME + GAP), GAP + row * (FRAME + GAP));
        }
        out
    }
}
