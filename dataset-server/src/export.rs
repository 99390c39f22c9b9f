//! `offcomm dataset export`: a dataset as numpy arrays in one `.npz`, PyMARL's padded layout.
//!
//! E episodes, padded to the longest one's T transitions; N agents. Every array is C-ordered,
//! little endian:
//!
//! ```text
//! obs            float32 (E, T+1, N, obs_dim)   observation rows (the last: after the final step)
//! state          float32 (E, T+1, state_dim)
//! avail_actions  uint8   (E, T+1, N, n_actions) 1 where available; all ones on padded rows
//! actions        int64   (E, T, N)
//! messages       float32 (E, T, N, N, comm_dim) messages[e, t, i, j] was sent by i to j
//! reward         float32 (E, T)
//! terminated     uint8   (E, T)                 1 at a true terminal step
//! filled         uint8   (E, T)                 1 where the transition is real, 0 on padding
//! source         int64   (E,)                   index into source_names
//! source_names   <U      (S,)                   source labels
//! actor_id       uint32  (E,)                   with seq: the episode's key in the dataset
//! seq            uint64  (E,)
//! seed           uint64  (E,)                   the environment's reset seed
//! steps          int64   (E,)                   real transitions of each episode
//! spec           <U      ()                     the environment spec, as JSON
//! ```
//!
//! Padding is zero except `avail_actions`. The file is what `numpy.savez` writes: a zip of
//! uncompressed `NAME.npy` entries (zip64 where an entry passes 4 GiB), loaded with `np.load`
//! and no pickle. Episodes are read one at a time, once per array, so memory stays at one
//! episode whatever the dataset size.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use offcomm_wire::Episode;
use zip::write::FileOptions;
use zip::{CompressionMethod, ZipWriter};

use crate::store::Dataset;
use crate::tools::{sibling, tool_io, ToolError};

/// What [`export`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    pub path: PathBuf,
    pub episodes: usize,
    /// T: the longest episode's transitions.
    pub max_steps: usize,
    pub bytes: u64,
}

impl std::fmt::Display for ExportReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}: {} episodes padded to {} steps, {:.1} MiB",
            self.path.display(),
            self.episodes,
            self.max_steps,
            self.bytes as f64 / (1 << 20) as f64
        )
    }
}

/// The header of a version 1.0 `.npy` file: magic, version, header length, then a Python dict
/// literal padded with spaces to a multiple of 64 bytes and ended by a newline.
pub fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape = match shape {
        [] => "()".to_string(),
        [d] => format!("({d},)"),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let unpadded = 10 + dict.len() + 1;
    dict.extend(std::iter::repeat_n(' ', unpadded.next_multiple_of(64) - unpadded));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// `strings` as a numpy `<U{width}` array's bytes: UTF-32 little endian, zero padded.
fn utf32(strings: &[&str]) -> (usize, Vec<u8>) {
    let width = strings.iter().map(|s| s.chars().count()).max().unwrap_or(0).max(1);
    let mut out = Vec::with_capacity(strings.len() * width * 4);
    for s in strings {
        let n = s.chars().count();
        for c in s.chars() {
            out.extend_from_slice(&(c as u32).to_le_bytes());
        }
        out.extend(std::iter::repeat_n(0u8, (width - n) * 4));
    }
    (width, out)
}

fn f32s(xs: &[f32]) -> Vec<u8> {
    xs.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// One array made of a fixed-size block per episode.
struct PerEpisode {
    name: &'static str,
    descr: &'static str,
    /// Shape after the E axis.
    shape: Vec<usize>,
    /// Bytes of one element.
    item: usize,
    /// The padding byte.
    pad: u8,
    /// The episode's real part: its leading bytes, the rest is padding.
    bytes: fn(&Episode) -> Vec<u8>,
}

/// Writes the dataset in `dir` (a store or a mixture) to the `.npz` file `out` (written beside
/// it under a temporary name and renamed when complete).
pub fn export(dir: &Path, out: &Path) -> Result<ExportReport, ToolError> {
    let ds = Dataset::open(dir)?;
    let s = ds.spec().clone();
    let (e, n) = (ds.len(), s.n_agents as usize);
    let t = (0..e).map(|i| ds.meta(i).map_or(0, |m| m.steps as usize)).max().unwrap_or(0);
    let (obs, state, na, comm) =
        (s.obs_dim as usize, s.state_dim as usize, s.n_actions as usize, s.comm_dim as usize);
    let arrays = [
        PerEpisode {
            name: "obs",
            descr: "<f4",
            shape: vec![t + 1, n, obs],
            item: 4,
            pad: 0,
            bytes: |ep| f32s(&ep.obs),
        },
        PerEpisode {
            name: "state",
            descr: "<f4",
            shape: vec![t + 1, state],
            item: 4,
            pad: 0,
            bytes: |ep| f32s(&ep.state),
        },
        PerEpisode {
            name: "avail_actions",
            descr: "|u1",
            shape: vec![t + 1, n, na],
            item: 1,
            pad: 1,
            bytes: |ep| ep.avail.clone(),
        },
        PerEpisode {
            name: "actions",
            descr: "<i8",
            shape: vec![t, n],
            item: 8,
            pad: 0,
            bytes: |ep| ep.actions.iter().flat_map(|&a| (a as i64).to_le_bytes()).collect(),
        },
        PerEpisode {
            name: "messages",
            descr: "<f4",
            shape: vec![t, n, n, comm],
            item: 4,
            pad: 0,
            bytes: |ep| f32s(&ep.messages),
        },
        PerEpisode {
            name: "reward",
            descr: "<f4",
            shape: vec![t],
            item: 4,
            pad: 0,
            bytes: |ep| f32s(&ep.reward),
        },
        PerEpisode {
            name: "terminated",
            descr: "|u1",
            shape: vec![t],
            item: 1,
            pad: 0,
            bytes: |ep| ep.terminated.clone(),
        },
        PerEpisode {
            name: "filled",
            descr: "|u1",
            shape: vec![t],
            item: 1,
            pad: 0,
            bytes: |ep| vec![1; ep.steps as usize],
        },
    ];

    let tmp = sibling(out, "partial");
    let file = File::create(&tmp).map_err(tool_io("creating", &tmp))?;
    let mut zip = ZipWriter::new(BufWriter::with_capacity(1 << 20, file));
    let zip_err = |e: zip::result::ZipError| ToolError::Io {
        op: "writing",
        path: tmp.clone(),
        source: std::io::Error::other(e.to_string()),
    };
    let io = |e: std::io::Error| ToolError::Io { op: "writing", path: tmp.clone(), source: e };

    let start = |zip: &mut ZipWriter<_>, name: &str, descr: &str, shape: &[usize], item: usize| {
        let payload = shape.iter().product::<usize>() * item;
        // zip64 only where needed: numpy reads both, other tools prefer plain entries
        let opts = FileOptions::default()
            .compression_method(CompressionMethod::Stored)
            .large_file(payload as u64 + 4096 >= u32::MAX as u64);
        zip.start_file(format!("{name}.npy"), opts).map_err(zip_err)?;
        zip.write_all(&npy_header(descr, shape)).map_err(io)
    };

    // The seed is in the frame's header only: kept from the first pass.
    let mut seeds = Vec::with_capacity(e);
    for a in &arrays {
        let mut shape = vec![e];
        shape.extend(&a.shape);
        start(&mut zip, a.name, a.descr, &shape, a.item)?;
        let block = a.shape.iter().product::<usize>() * a.item;
        let padding = vec![a.pad; block];
        for i in 0..e {
            let ep = ds.episode(i)?;
            if seeds.len() < e {
                seeds.push(ep.seed);
            }
            let real = (a.bytes)(&ep);
            debug_assert!(real.len() <= block, "{} of episode {i}", a.name);
            zip.write_all(&real).map_err(io)?;
            zip.write_all(&padding[real.len()..]).map_err(io)?;
        }
    }

    let names: Vec<String> = ds.sources().map(|s| s.name.to_string()).collect();
    let metas: Vec<_> = (0..e).map(|i| ds.meta(i).expect("index below len")).collect();
    let source: Vec<u8> = metas
        .iter()
        .flat_map(|m| (names.iter().position(|n| n == m.source).unwrap_or(0) as i64).to_le_bytes())
        .collect();
    start(&mut zip, "source", "<i8", &[e], 8)?;
    zip.write_all(&source).map_err(io)?;

    let refs: Vec<&str> = names.iter().map(String::as_str).collect();
    let (width, bytes) = utf32(&refs);
    let descr = format!("<U{width}");
    start(&mut zip, "source_names", &descr, &[names.len()], 4 * width)?;
    zip.write_all(&bytes).map_err(io)?;

    let column =
        |f: &dyn Fn(&crate::store::EpisodeMeta<'_>) -> Vec<u8>| metas.iter().flat_map(f).collect::<Vec<u8>>();
    start(&mut zip, "actor_id", "<u4", &[e], 4)?;
    zip.write_all(&column(&|m| m.actor_id.to_le_bytes().to_vec())).map_err(io)?;
    start(&mut zip, "seq", "<u8", &[e], 8)?;
    zip.write_all(&column(&|m| m.seq.to_le_bytes().to_vec())).map_err(io)?;
    start(&mut zip, "seed", "<u8", &[e], 8)?;
    zip.write_all(&seeds.iter().flat_map(|s| s.to_le_bytes()).collect::<Vec<u8>>()).map_err(io)?;
    start(&mut zip, "steps", "<i8", &[e], 8)?;
    zip.write_all(&column(&|m| (m.steps as i64).to_le_bytes().to_vec())).map_err(io)?;

    let spec_json = serde_json::to_string(&s).expect("spec serializes");
    let (width, bytes) = utf32(&[&spec_json]);
    let descr = format!("<U{width}");
    start(&mut zip, "spec", &descr, &[], 4 * width)?;
    zip.write_all(&bytes).map_err(io)?;

    let file = zip.finish().map_err(zip_err)?.into_inner().map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(io)?;
    drop(file);
    std::fs::rename(&tmp, out).map_err(tool_io("renaming the finished export to", out))?;
    let bytes = std::fs::metadata(out).map_err(tool_io("reading the size of", out))?.len();
    Ok(ExportReport { path: out.to_path_buf(), episodes: e, max_steps: t, bytes })
}
