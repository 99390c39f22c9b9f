//! Draws one episode of a StarCraft-like map as a PNG strip (every `EVERY`-th step, 4 a row):
//!
//!     cargo run -p offcomm-envs --example render -- MAP [SOURCE] [SEED] [OUT.png] [EVERY]
//!     cargo run -p offcomm-envs --example render -- 1o10b_vs_1r expert 3 /tmp/1o10b.png 5
//!
//! It prints the episode's length and return. To draw a stored episode instead, decode it
//! (`offcomm_envs::Episode::decode`) and pass it to `Painter::strip` the same way.

use std::fs::File;
use std::io::BufWriter;

use offcomm_envs::smac::render::Painter;
use offcomm_envs::{make_source, run_episode, EnvConfig, Smac, SmacConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |k: usize, default: &str| args.get(k).cloned().unwrap_or_else(|| default.to_string());
    let cfg = SmacConfig::new(&arg(0, "3b_vs_1h1m"));
    let (source, seed, out) = (arg(1, "expert"), arg(2, "0").parse()?, arg(3, "episode.png"));
    let every: usize = arg(4, "4").parse()?;

    let mut env = Smac::new(&cfg)?;
    let mut src = make_source(&source, &EnvConfig::Smac(cfg.clone()))?;
    let ep = run_episode(&mut env, &mut *src, seed, 0, 0);
    println!("{} {source} seed {seed}: {} steps, return {:.2}", cfg.map, ep.steps, ep.ret());

    let img = Painter::new(&cfg)?.strip(&ep, every, 4);
    let mut png = png::Encoder::new(BufWriter::new(File::create(&out)?), img.width, img.height);
    png.set_color(png::ColorType::Rgba);
    png.set_depth(png::BitDepth::Eight);
    png.write_header()?.write_image_data(&img.rgba)?;
    println!("wrote {out} ({} x {} pixels)", img.width, img.height);
    Ok(())
}
