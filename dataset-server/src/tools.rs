//! What the `dataset` commands report about a store directory: `info` and `verify`.

use std::fmt;
use std::fs;
use std::path::{Path, PathBuf};

use offcomm_wire::EnvSpec;

use crate::store::{
    io_err, parse_segment_name, read_manifest, Damage, Dataset, Manifest, StoreError, TornTail,
};

/// One source's share of a store.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceInfo {
    pub name: String,
    pub episodes: u64,
    pub mean_return: f64,
}

/// A summary of a store.
#[derive(Debug, Clone, PartialEq)]
pub struct Info {
    pub dir: PathBuf,
    pub spec: EnvSpec,
    pub episodes: u64,
    pub segments: usize,
    /// Bytes of all segments.
    pub bytes: u64,
    pub sources: Vec<SourceInfo>,
    /// The numbers come from the manifest, which matched the segment files; otherwise from a
    /// scan of every record.
    pub from_manifest: bool,
}

/// Summarises the store in `dir`: from the manifest when its segment lengths match the files
/// (no record is read), else by scanning the segments as [`Dataset::open`] does.
pub fn info(dir: &Path) -> Result<Info, StoreError> {
    if let Some(m) = read_manifest(dir)? {
        if manifest_is_current(dir, &m)? {
            return Ok(Info {
                dir: dir.to_path_buf(),
                episodes: m.total_episodes,
                segments: m.segments.len(),
                bytes: m.segments.iter().map(|s| s.bytes).sum(),
                sources: m
                    .sources
                    .iter()
                    .map(|s| SourceInfo {
                        name: s.source.clone(),
                        episodes: s.episodes,
                        mean_return: if s.episodes == 0 { 0.0 } else { s.return_sum / s.episodes as f64 },
                    })
                    .collect(),
                spec: m.spec,
                from_manifest: true,
            });
        }
    }
    let ds = Dataset::open(dir)?;
    let bytes = segment_files(dir)?.iter().map(|(_, len)| len).sum();
    Ok(Info {
        dir: dir.to_path_buf(),
        spec: ds.spec().clone(),
        episodes: ds.len() as u64,
        segments: ds.segments(),
        bytes,
        sources: ds
            .sources()
            .map(|s| SourceInfo {
                name: s.name.to_string(),
                episodes: s.episodes,
                mean_return: s.mean_return(),
            })
            .collect(),
        from_manifest: false,
    })
}

/// Segment file names and lengths, sorted by name.
fn segment_files(dir: &Path) -> Result<Vec<(String, u64)>, StoreError> {
    let mut files = Vec::new();
    for entry in fs::read_dir(dir).map_err(io_err("listing", dir))? {
        let entry = entry.map_err(io_err("listing", dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if parse_segment_name(&name).is_some() {
            let len = entry.metadata().map_err(io_err("reading the size of", &entry.path()))?.len();
            files.push((name, len));
        }
    }
    files.sort();
    Ok(files)
}

fn manifest_is_current(dir: &Path, m: &Manifest) -> Result<bool, StoreError> {
    let files = segment_files(dir)?;
    Ok(files.len() == m.segments.len()
        && files.iter().zip(&m.segments).all(|((name, len), s)| *name == s.file && *len == s.bytes))
}

impl fmt::Display for Info {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = &self.spec;
        writeln!(
            f,
            "{}: {} episodes, {} segments, {:.1} MiB",
            self.dir.display(),
            self.episodes,
            self.segments,
            self.bytes as f64 / (1 << 20) as f64
        )?;
        writeln!(
            f,
            "env {}: {} agents, obs {}, state {}, actions {}, comm {}, limit {}",
            s.name, s.n_agents, s.obs_dim, s.state_dim, s.n_actions, s.comm_dim, s.episode_limit
        )?;
        let w = self.sources.iter().map(|s| s.name.len()).max().unwrap_or(0).max("source".len());
        writeln!(f, "{:<w$}  {:>10}  {:>12}", "source", "episodes", "mean return")?;
        for src in &self.sources {
            writeln!(f, "{:<w$}  {:>10}  {:>12.4}", src.name, src.episodes, src.mean_return)?;
        }
        if !self.from_manifest {
            writeln!(f, "(counted by a scan: the manifest is missing or older than the segments)")?;
        }
        Ok(())
    }
}

/// What [`verify`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifyReport {
    pub dir: PathBuf,
    pub segments: usize,
    /// Episodes whose record crcs match and whose frame validates.
    pub episodes: u64,
    /// Records skipped because an earlier record has the same `(actor_id, seq)`.
    pub duplicates: u64,
    /// Every damaged region, with its file and offset.
    pub damaged: Vec<Damage>,
    /// An unreadable end of the last segment: left by a crash (or a write in progress), never
    /// an acknowledged episode; the next `Store::open` cuts it.
    pub torn_tail: Option<TornTail>,
    /// The manifest's episode count, when it has one.
    pub manifest_episodes: Option<u64>,
}

impl VerifyReport {
    /// No damaged record. A torn tail does not count: it holds no acknowledged episode.
    pub fn is_ok(&self) -> bool {
        self.damaged.is_empty()
    }
}

/// Checks every record's crcs and validates every episode frame (as `Episode::check_frame`,
/// the decoder's checks without the copy). Reads everything; writes nothing.
pub fn verify(dir: &Path) -> Result<VerifyReport, StoreError> {
    let manifest = read_manifest(dir)?;
    let ds = Dataset::open(dir)?;
    Ok(VerifyReport {
        dir: dir.to_path_buf(),
        segments: ds.segments(),
        episodes: ds.len() as u64,
        duplicates: ds.duplicates(),
        damaged: ds.damaged().to_vec(),
        torn_tail: ds.torn_tail().cloned(),
        manifest_episodes: manifest.map(|m| m.total_episodes),
    })
}

impl fmt::Display for VerifyReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let verdict = if self.is_ok() { "ok" } else { "DAMAGED" };
        writeln!(
            f,
            "{}: {verdict}: {} episodes in {} segments, {} damaged regions",
            self.dir.display(),
            self.episodes,
            self.segments,
            self.damaged.len()
        )?;
        for d in &self.damaged {
            writeln!(f, "  damaged: {d}")?;
        }
        if let Some(t) = &self.torn_tail {
            writeln!(f, "  {t} (cut at the next open for writing)")?;
        }
        if self.duplicates > 0 {
            writeln!(f, "  {} duplicate records skipped", self.duplicates)?;
        }
        if let Some(m) = self.manifest_episodes {
            if m > self.episodes {
                writeln!(
                    f,
                    "  the manifest counts {m} episodes, {} more than are readable",
                    m - self.episodes
                )?;
            }
        }
        Ok(())
    }
}
