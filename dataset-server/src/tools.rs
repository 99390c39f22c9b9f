//! The `dataset` commands: `info` and `verify` report on a dataset folder; `mix` builds a named
//! mixture of several, `mask` writes a copy with some senders' messages zeroed, and `export`
//! writes numpy arrays (`export.rs`).

use std::fmt;
use std::fs;
use std::io;
use std::path::{Component, Path, PathBuf};

use offcomm_wire::{EnvSpec, Episode};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

pub use crate::export::{export, ExportReport};
use crate::store::{
    io_err, parse_segment_name, read_manifest, read_mixture, write_mixture, Appended, Damage, Dataset,
    Manifest, MixtureManifest, MixtureMember, Store, StoreError, StoreOptions, TornTail, FORMAT_VERSION,
};

/// Why a tool refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0}")]
    Invalid(String),
    #[error("{path} already exists: choose a new output or remove it")]
    Exists { path: PathBuf },
    #[error("{op} {path}")]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
}

pub(crate) fn tool_io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> ToolError + 'a {
    move |source| ToolError::Io { op, path: path.to_path_buf(), source }
}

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
    /// The name and member count of a mixture.
    pub mixture: Option<(String, usize)>,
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
                mixture: None,
            });
        }
    }
    let ds = Dataset::open(dir)?;
    let mut bytes = 0;
    for m in ds.members() {
        bytes += segment_files(&m.dir)?.iter().map(|(_, len)| len).sum::<u64>();
    }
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
        mixture: ds.mixture().map(|name| (name.to_string(), ds.members().len())),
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
        let mut by_name: Vec<&SourceInfo> = self.sources.iter().collect();
        by_name.sort_by(|a, b| a.name.cmp(&b.name));
        for src in by_name {
            writeln!(f, "{:<w$}  {:>10}  {:>12.4}", src.name, src.episodes, src.mean_return)?;
        }
        if let Some((name, members)) = &self.mixture {
            writeln!(f, "mixture `{name}` of {members} stores (read in place, nothing copied)")?;
        } else if !self.from_manifest {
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

/// Whether the datasets (stores or mixtures) at `a` and `b` hold the same episodes, as a learner
/// sees them: the same spec, the same sources, and per source the same episodes in episode
/// order ([`Dataset::in_episode_order`]), however each collection's episodes happened to be
/// stored. `None` if so; otherwise the first difference. Reads every episode of both.
pub fn difference(a: &Path, b: &Path) -> Result<Option<String>, StoreError> {
    let (a, b) = (Dataset::open(a)?, Dataset::open(b)?);
    if a.spec() != b.spec() {
        return Ok(Some(format!("the environments differ ({} against {})", a.spec().name, b.spec().name)));
    }
    let counts = |d: &Dataset| {
        let mut v: Vec<(String, u64)> = d.sources().map(|s| (s.name.to_string(), s.episodes)).collect();
        v.sort();
        v
    };
    let (ca, cb) = (counts(&a), counts(&b));
    if ca != cb {
        return Ok(Some(format!("the sources or their episode counts differ ({ca:?} against {cb:?})")));
    }
    for (source, _) in &ca {
        let (ea, eb) = (a.in_episode_order(source, a.len()), b.in_episode_order(source, b.len()));
        for (&i, &j) in ea.iter().zip(&eb) {
            let (x, y) = (a.episode(i as usize)?, b.episode(j as usize)?);
            if x != y {
                return Ok(Some(format!("episode {} of `{source}` differs", x.seq)));
            }
        }
    }
    Ok(None)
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

// ---------------------------------------------------------------------------------------------
// mix

/// How [`mix`] builds a mixture.
#[derive(Debug, Clone, PartialEq)]
pub struct MixOptions {
    /// e.g. `Room-expert-expert-medium`.
    pub name: String,
    /// Copy the episodes into a new store instead of writing a mixture manifest.
    pub copy: bool,
    /// Take the first this many episodes of every source folder (all when `None`).
    pub take: Option<u64>,
}

/// Builds the mixture `opts.name` of the datasets in `dirs` at `out`, a new folder: by default
/// a `mixture.json` that lists the folders (relative to `out`) and how many of their first
/// episodes belong to it, read in place by [`Dataset::open`]; with `copy`, a store holding a
/// copy of those episodes, re-keyed (see [`copy_into`]).
pub fn mix(dirs: &[PathBuf], out: &Path, opts: &MixOptions) -> Result<Info, ToolError> {
    if dirs.is_empty() {
        return Err(ToolError::Invalid("mix needs at least one source dataset folder".into()));
    }
    if opts.name.is_empty() {
        return Err(ToolError::Invalid("the mixture needs a name (--name)".into()));
    }
    ensure_new(out)?;
    let mut members = Vec::new();
    let mut spec: Option<EnvSpec> = None;
    for dir in dirs {
        if read_mixture(dir)?.is_some() {
            return Err(ToolError::Invalid(format!(
                "{} is a mixture: list its member folders instead (or mix with --copy)",
                dir.display()
            )));
        }
        let ds = Dataset::open(dir)?;
        match &spec {
            None => spec = Some(ds.spec().clone()),
            Some(s) if s != ds.spec() => {
                return Err(ToolError::Invalid(format!(
                    "{} holds episodes of {:?}, {} of {:?}: a mixture mixes sources of one task",
                    dir.display(),
                    ds.spec(),
                    dirs[0].display(),
                    s
                )))
            }
            Some(_) => {}
        }
        let episodes = match opts.take {
            None => ds.len() as u64,
            Some(n) if n <= ds.len() as u64 => n,
            Some(n) => {
                return Err(ToolError::Invalid(format!(
                    "--take {n}: {} holds only {} episodes",
                    dir.display(),
                    ds.len()
                )))
            }
        };
        let abs = fs::canonicalize(dir).map_err(tool_io("resolving", dir))?;
        members.push((abs, episodes));
    }
    let spec = spec.expect("at least one folder");
    let manifest = |base: &Path| MixtureManifest {
        format_version: FORMAT_VERSION,
        name: opts.name.clone(),
        spec: spec.clone(),
        members: members
            .iter()
            .map(|(dir, episodes)| MixtureMember { dir: relative(base, dir), episodes: *episodes })
            .collect(),
    };
    if opts.copy {
        // Read through a mixture manifest in a scratch folder, then copy.
        let scratch = sibling(out, "mixing");
        let _ = fs::remove_dir_all(&scratch);
        fs::create_dir_all(&scratch).map_err(tool_io("creating", &scratch))?;
        let base = fs::canonicalize(&scratch).map_err(tool_io("resolving", &scratch))?;
        write_mixture(&scratch, &manifest(&base))?;
        let ds = Dataset::open(&scratch)?;
        let copied = copy_into(&ds, out, |_, _| {});
        let _ = fs::remove_dir_all(&scratch);
        copied?;
        write_json(&out.join("origin.json"), &Origin::Mix { name: &opts.name, members: &members })?;
    } else {
        fs::create_dir_all(out).map_err(tool_io("creating", out))?;
        let base = fs::canonicalize(out).map_err(tool_io("resolving", out))?;
        write_mixture(out, &manifest(&base))?;
    }
    info(out).map_err(Into::into)
}

/// Where a copied dataset came from: written as `origin.json` beside its segments.
#[derive(Serialize)]
#[serde(rename_all = "snake_case", tag = "tool")]
enum Origin<'a> {
    Mix { name: &'a str, members: &'a [(PathBuf, u64)] },
    Mask { from: &'a Path, seed: u64, groups: &'a [MaskGroupReport] },
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<(), ToolError> {
    let mut json = serde_json::to_vec_pretty(value).expect("serializes");
    json.push(b'\n');
    fs::write(path, json).map_err(tool_io("writing", path))
}

/// Refuses an output that exists (an empty folder is fine).
fn ensure_new(out: &Path) -> Result<(), ToolError> {
    match fs::read_dir(out) {
        Ok(mut entries) => match entries.next() {
            None => Ok(()),
            Some(_) => Err(ToolError::Exists { path: out.to_path_buf() }),
        },
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(_) => Err(ToolError::Exists { path: out.to_path_buf() }),
    }
}

/// `out` with `.<what>` appended to its file name, in the same folder.
pub(crate) fn sibling(out: &Path, what: &str) -> PathBuf {
    let mut name = out.file_name().map(|n| n.to_os_string()).unwrap_or_else(|| "out".into());
    name.push(format!(".{what}"));
    out.with_file_name(name)
}

/// The path of `to` relative to the folder `base` (both absolute and canonical).
fn relative(base: &Path, to: &Path) -> PathBuf {
    let b: Vec<Component> = base.components().collect();
    let t: Vec<Component> = to.components().collect();
    let common = b.iter().zip(&t).take_while(|(x, y)| x == y).count();
    if common == 0 {
        return to.to_path_buf();
    }
    let mut rel = PathBuf::new();
    for _ in common..b.len() {
        rel.push("..");
    }
    for c in &t[common..] {
        rel.push(c);
    }
    if rel.as_os_str().is_empty() {
        rel.push(".");
    }
    rel
}

/// Writes every episode of `ds`, in order and passed through `edit(index, episode)`, into a new
/// store at `out` (built in a scratch folder beside it and renamed when complete). Episodes keep
/// their `(actor_id, seq)` key, except that the episodes of member m of a mixture of several
/// get actor id `m << 16 | actor_id` (the members number their episodes independently, and a
/// store drops repeated keys).
pub fn copy_into(
    ds: &Dataset,
    out: &Path,
    mut edit: impl FnMut(usize, &mut Episode),
) -> Result<(), ToolError> {
    ensure_new(out)?;
    let scratch = sibling(out, "partial");
    let _ = fs::remove_dir_all(&scratch);
    let rekey = ds.members().len() > 1;
    if rekey && ds.members().len() > 1 << 16 {
        return Err(ToolError::Invalid("a copy re-keys at most 65536 members".into()));
    }
    let (mut store, _) = Store::open(&scratch, StoreOptions::new(ds.spec().clone()))?;
    for i in 0..ds.len() {
        let mut ep = ds.episode(i)?;
        if rekey {
            if ep.actor_id >= 1 << 16 {
                return Err(ToolError::Invalid(format!(
                    "actor id {} of episode {i} does not fit the re-keying of a mixture copy (below 65536)",
                    ep.actor_id
                )));
            }
            ep.actor_id |= (ds.member_of(i) as u32) << 16;
        }
        edit(i, &mut ep);
        if store.append_episode(&ep)? == Appended::Duplicate {
            return Err(ToolError::Invalid(format!(
                "episode {i} repeats the key (actor {}, seq {}) of an earlier one",
                ep.actor_id, ep.seq
            )));
        }
        if (i + 1) % 4096 == 0 {
            store.sync()?;
        }
    }
    store.close()?;
    let _ = fs::remove_file(scratch.join("LOCK"));
    if out.exists() {
        fs::remove_dir(out).map_err(tool_io("replacing the empty folder", out))?;
    }
    fs::rename(&scratch, out).map_err(tool_io("renaming the finished copy to", out))
}

// ---------------------------------------------------------------------------------------------
// mask

/// One group of [`mask`]: these senders' messages are zeroed in `share` of each source's
/// episodes (`None`: in all the episodes no earlier group took).
#[derive(Debug, Clone, PartialEq)]
pub struct MaskGroup {
    pub senders: Vec<u32>,
    pub share: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MaskGroupReport {
    pub senders: Vec<u32>,
    pub share: Option<f64>,
    /// Episodes masked by this group.
    pub episodes: u64,
}

/// What [`mask`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct MaskReport {
    pub out: PathBuf,
    pub episodes: u64,
    pub groups: Vec<MaskGroupReport>,
}

impl fmt::Display for MaskReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}: {} episodes", self.out.display(), self.episodes)?;
        for g in &self.groups {
            let share = g.share.map_or("the rest".to_string(), |s| format!("share {s}"));
            writeln!(f, "  senders {:?} zeroed in {} episodes ({share})", g.senders, g.episodes)?;
        }
        let masked: u64 = self.groups.iter().map(|g| g.episodes).sum();
        writeln!(f, "  {} episodes unchanged", self.episodes - masked)
    }
}

/// Parses a sender list such as `0-3`, `4,6` or `0-1,5`.
pub fn parse_senders(text: &str) -> Result<Vec<u32>, ToolError> {
    let bad = || ToolError::Invalid(format!("senders `{text}`: expected a list such as 0-3 or 0,2,5"));
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (u32, u32) =
                    (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
                if a > b {
                    return Err(bad());
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().map_err(|_| bad())?),
        }
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// Writes a copy of the dataset in `dir` at `out` in which group g's senders send zeros (every
/// message `m[t][i][j]` with i a sender of g) in its share of the episodes (paper, appendix G).
/// Shares are taken within each source, so every source is masked alike: a source's episodes
/// are shuffled (ChaCha8, `seed`, one stream per source) and cut in order, group 1 first. The
/// groups take disjoint episodes; a group without a share takes every episode left, and must
/// be the last. `origin.json` beside the copy records the source folder, the seed and the
/// groups.
pub fn mask(dir: &Path, out: &Path, groups: &[MaskGroup], seed: u64) -> Result<MaskReport, ToolError> {
    let ds = Dataset::open(dir)?;
    let n = ds.spec().n_agents;
    if groups.is_empty() {
        return Err(ToolError::Invalid("mask needs at least one group of senders (--senders)".into()));
    }
    let mut total = 0.0;
    for (g, group) in groups.iter().enumerate() {
        if group.senders.is_empty() {
            return Err(ToolError::Invalid(format!("group {} has no sender", g + 1)));
        }
        if let Some(&s) = group.senders.iter().find(|&&s| s >= n) {
            return Err(ToolError::Invalid(format!("sender {s}: the dataset's agents are 0..{n}")));
        }
        match group.share {
            Some(share) if !(0.0..=1.0).contains(&share) => {
                return Err(ToolError::Invalid(format!("share {share} is not in [0, 1]")))
            }
            Some(share) => total += share,
            None if g + 1 < groups.len() => {
                return Err(ToolError::Invalid("only the last group may go without a share".into()))
            }
            None => {}
        }
    }
    if total > 1.0 + 1e-9 {
        return Err(ToolError::Invalid(format!("the shares add up to {total}, more than 1")));
    }
    let mut group_of: Vec<Option<usize>> = vec![None; ds.len()];
    let names: Vec<String> = ds.sources().map(|s| s.name.to_string()).collect();
    for (stream, name) in names.iter().enumerate() {
        let mut pool: Vec<u32> = ds.episodes_of(name).to_vec();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream as u64);
        pool.shuffle(&mut rng);
        let len = pool.len() as f64;
        let (mut start, mut cum) = (0usize, 0.0);
        for (g, group) in groups.iter().enumerate() {
            let end = match group.share {
                Some(share) => {
                    cum += share;
                    ((cum * len).round() as usize).min(pool.len())
                }
                None => pool.len(),
            };
            for &i in &pool[start..end.max(start)] {
                group_of[i as usize] = Some(g);
            }
            start = end.max(start);
        }
    }
    let spec = ds.spec().clone();
    let (n, p) = (spec.n_agents as usize, spec.comm_dim as usize);
    let mut counts = vec![0u64; groups.len()];
    copy_into(&ds, out, |i, ep| {
        if let Some(g) = group_of[i] {
            counts[g] += 1;
            for t in 0..ep.steps as usize {
                for &s in &groups[g].senders {
                    let at = (t * n + s as usize) * n * p;
                    ep.messages[at..at + n * p].fill(0.0);
                }
            }
        }
    })?;
    let report = MaskReport {
        out: out.to_path_buf(),
        episodes: ds.len() as u64,
        groups: groups
            .iter()
            .zip(&counts)
            .map(|(g, &episodes)| MaskGroupReport { senders: g.senders.clone(), share: g.share, episodes })
            .collect(),
    };
    write_json(&out.join("origin.json"), &Origin::Mask { from: dir, seed, groups: &report.groups })?;
    Ok(report)
}
