//! The episode store: durable, append-only, multi-source, in one directory.
//!
//! # Layout
//!
//! ```text
//! DIR/manifest.json     summary: spec, per-source counts and return sums, segment lengths
//! DIR/seg-000000.ocs    segments, appended in order; only the last one is ever written
//! DIR/seg-000001.ocs
//! DIR/LOCK              held (flock) by the one `Store` that writes the directory
//! ```
//!
//! A *mixture* is a directory holding only `mixture.json` ([`MixtureManifest`]): a name, the
//! spec, and a list of member stores, each with the number of its first episodes that belong
//! to the mixture. [`Dataset::open`] reads a mixture as one dataset (the members' episodes in
//! member order, sources merged by label) without copying an episode; [`Store::open`] refuses
//! it (a mixture is read-only). Members are plain stores; member paths are relative to the
//! mixture directory (absolute ones work too).
//!
//! A segment is a 16-byte header, then records, each starting 8-byte aligned:
//!
//! ```text
//! segment header  "OCSG" | format version u16 | 0u16 | segment number u32 | crc32 of bytes 0..12
//! record header   "OCRD" | frame length u32 | crc32 of body u32 | crc32 of bytes 0..12
//! record body     the episode's wire frame, unchanged, then 0 to 7 zero bytes up to 8-alignment
//! ```
//!
//! All integers are little endian; the crc is CRC-32 (IEEE, `crc32fast`). Every byte of a segment
//! is covered by a crc, so a flipped byte anywhere is detected. Alignment lets
//! [`Episode::check_frame`] read a memory-mapped frame without copying it.
//!
//! # Durability
//!
//! [`Store::append`] buffers; [`Store::sync`] writes the buffer, `fdatasync`s the segment (and the
//! directory after a new segment was made) and only then counts the episodes as durable, so one
//! sync commits a whole group. A segment is synced before the next one is created, so only the
//! last segment can have a torn tail.
//!
//! The segments are the truth. The manifest is a summary, rewritten atomically (temporary file,
//! fsync, rename, fsync of the directory) by `sync` and `close`, and rebuilt by [`Store::open`]
//! whenever it disagrees with the segments.
//!
//! # Recovery rules (applied by [`Store::open`]; [`Dataset::open`] applies them without writing)
//!
//! Records are read in order. At an invalid record (bad magic, bad header crc, impossible length,
//! bad body crc, or cut short by the end of the file) the scan looks for the next valid record
//! at the following 8-aligned offsets (valid: magic, header crc and body crc all match):
//! - none found, in the last segment: a torn tail; the file is truncated at the invalid record and
//!   the cut is reported as [`Recovery::torn_tail`]. An unreadable last record is cut this way even
//!   if it was once synced: it cannot be told from a torn write, and it is unreadable either way.
//! - none found, in an earlier segment, or one found anywhere: the bytes up to it are reported as
//!   [`Damage`] and skipped, and left in the file (nothing that might be data is destroyed).
//!
//! A record whose crc matches but whose frame does not validate is reported as damage and skipped.
//! A record repeating an earlier `(actor_id, seq)` is skipped and counted. A valid record of
//! another environment spec is an error for `Store::open` (a store never mixes tasks) and damage
//! for `Dataset::open`. Nothing in a segment can make the scan panic.

use std::borrow::Cow;
use std::collections::{BTreeSet, HashMap};
use std::fmt;
use std::fs::{self, File, OpenOptions, TryLockError};
use std::io::{self, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use memmap2::Mmap;
use offcomm_wire::{EnvSpec, Episode, FrameMeta, MAX_FRAME_BYTES};
use serde::{Deserialize, Serialize};

/// Version of the segment and manifest format; a store of another version is refused.
pub const FORMAT_VERSION: u16 = 1;
/// First bytes of every segment file.
pub const SEGMENT_MAGIC: [u8; 4] = *b"OCSG";
/// First bytes of every record.
pub const RECORD_MAGIC: [u8; 4] = *b"OCRD";
/// Bytes of a segment header.
pub const SEGMENT_HEADER_BYTES: u64 = 16;
/// Bytes of a record header.
pub const RECORD_HEADER_BYTES: u64 = 16;
/// Records start at multiples of this many bytes.
pub const RECORD_ALIGN: u64 = 8;
/// Segment size used by [`StoreOptions::new`]: 64 MiB.
pub const DEFAULT_SEGMENT_BYTES: u64 = 64 << 20;
/// Largest segment size accepted, so that record offsets fit in 32 bits.
pub const MAX_SEGMENT_BYTES: u64 = 2 << 30;
/// Name of the manifest in the store directory.
pub const MANIFEST: &str = "manifest.json";

/// Name of the manifest of a mixture of stores.
pub const MIXTURE: &str = "mixture.json";

const MANIFEST_TMP: &str = "manifest.json.tmp";
const LOCK: &str = "LOCK";
/// Appends are gathered in a buffer of this size; larger records are written straight through.
const WRITE_BUFFER: usize = 1 << 20;
const ZEROS: [u8; RECORD_ALIGN as usize] = [0; RECORD_ALIGN as usize];

/// Why the store refused or failed. Every variant names what it was about.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{op} {path}")]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("environment spec mismatch: the store holds {expected:?}, got {got:?}")]
    SpecMismatch { expected: Box<EnvSpec>, got: Box<EnvSpec> },
    #[error("{path}: format version {got}, this build reads version {expected}")]
    Version { path: PathBuf, expected: u16, got: u16 },
    #[error("manifest {path} is unreadable ({why}): remove it to rebuild it from the segments")]
    Manifest { path: PathBuf, why: String },
    #[error("{path} is held by another store: stop the process that writes it first")]
    Locked { path: PathBuf },
    #[error("{path} is not an episode store: it has no manifest and no episodes")]
    NotAStore { path: PathBuf },
    #[error("episode frame of {got} bytes is over the limit of {limit}")]
    FrameTooLarge { got: usize, limit: usize },
    #[error("a store holds at most {limit} sources")]
    TooManySources { limit: usize },
    #[error("invalid store options: {why}")]
    Options { why: String },
    #[error("episode {index} is out of range: the store holds {len}")]
    OutOfRange { index: usize, len: usize },
    #[error("record at byte {offset} of {path} is damaged: {why}")]
    Corrupt { path: PathBuf, offset: u64, why: String },
    #[error("the store failed on an earlier io error and takes no more writes: reopen it to recover")]
    Failed,
    #[error("mixture {path}: {why}")]
    Mixture { path: PathBuf, why: String },
}

pub(crate) fn io_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> StoreError + 'a {
    move |source| StoreError::Io { op, path: path.to_path_buf(), source }
}

/// How a store is opened for writing.
#[derive(Debug, Clone)]
pub struct StoreOptions {
    /// The environment every episode must belong to; an existing store must hold the same.
    pub spec: EnvSpec,
    /// A new segment is begun before a record would take the current one past this many bytes;
    /// a record larger than this gets a segment of its own. In `1..=MAX_SEGMENT_BYTES`.
    pub segment_bytes: u64,
    /// Least time between two manifest rewrites by [`Store::sync`]; zero rewrites it at every
    /// sync. A skipped rewrite costs nothing in durability (the segments are the truth), and
    /// saves two fsyncs per sync.
    pub manifest_interval: Duration,
}

impl StoreOptions {
    /// 64 MiB segments, manifest rewritten at every sync.
    pub fn new(spec: EnvSpec) -> StoreOptions {
        StoreOptions { spec, segment_bytes: DEFAULT_SEGMENT_BYTES, manifest_interval: Duration::ZERO }
    }
}

/// What [`Store::append`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// Written to the buffer; durable once the next [`Store::sync`] returns.
    Stored,
    /// A copy with this `(actor_id, seq)` was appended before; nothing was written. That copy
    /// too is durable only once the next `sync` returns, so acknowledge a duplicate after it, as
    /// a stored episode.
    Duplicate,
}

/// What is known of one stored episode without reading its frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeMeta<'a> {
    pub source: &'a str,
    pub actor_id: u32,
    pub seq: u64,
    /// Number of transitions T.
    pub steps: u32,
    /// Sum of rewards.
    pub ret: f32,
    /// Segment file holding the record.
    pub file: &'a Path,
    /// Byte offset of the record header in `file`.
    pub offset: u64,
    /// Bytes of the episode frame.
    pub len: u32,
}

/// One source's share of a store.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SourceSummary<'a> {
    pub name: &'a str,
    pub episodes: u64,
    /// Sum of episode returns.
    pub return_sum: f64,
}

impl SourceSummary<'_> {
    /// Mean episode return; 0 for a source without episodes.
    pub fn mean_return(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.return_sum / self.episodes as f64
        }
    }
}

/// What is wrong with a region of a segment.
#[derive(Debug, Clone, PartialEq)]
pub enum DamageKind {
    /// The file ends inside the record.
    Incomplete,
    BadMagic,
    BadHeaderCrc,
    /// The header crc matches but the length is over the frame limit.
    BadLength {
        len: u32,
    },
    BadBodyCrc,
    BadSegmentHeader {
        why: String,
    },
    /// The crc matches but the frame is not a valid episode.
    Undecodable {
        why: String,
    },
    /// A valid episode of another environment.
    ForeignSpec {
        name: String,
    },
}

impl fmt::Display for DamageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DamageKind::Incomplete => write!(f, "record cut short by the end of the file"),
            DamageKind::BadMagic => write!(f, "bad record magic"),
            DamageKind::BadHeaderCrc => write!(f, "bad record header crc"),
            DamageKind::BadLength { len } => write!(f, "record length {len} over the frame limit"),
            DamageKind::BadBodyCrc => write!(f, "bad record body crc"),
            DamageKind::BadSegmentHeader { why } => write!(f, "bad segment header: {why}"),
            DamageKind::Undecodable { why } => write!(f, "crc ok but not a valid episode: {why}"),
            DamageKind::ForeignSpec { name } => write!(f, "episode of another environment ({name})"),
        }
    }
}

/// A damaged region of a segment, skipped by readers.
#[derive(Debug, Clone, PartialEq)]
pub struct Damage {
    pub file: PathBuf,
    /// Byte offset where the damage starts (a record or segment header).
    pub offset: u64,
    /// Bytes skipped, up to the next valid record or the end of the file.
    pub bytes: u64,
    pub kind: DamageKind,
}

impl fmt::Display for Damage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} at byte {}: {} ({} bytes skipped)",
            self.file.display(),
            self.offset,
            self.kind,
            self.bytes
        )
    }
}

/// The unreadable end of the last segment: cut by [`Store::open`], only reported by readers.
#[derive(Debug, Clone, PartialEq)]
pub struct TornTail {
    pub file: PathBuf,
    /// Where the cut is (the file's new length).
    pub offset: u64,
    /// Bytes after `offset`.
    pub bytes: u64,
    /// What was wrong with the first record there.
    pub kind: DamageKind,
}

impl fmt::Display for TornTail {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "torn tail of {} bytes at byte {} of {}: {}",
            self.bytes,
            self.offset,
            self.file.display(),
            self.kind
        )
    }
}

/// What [`Store::open`] found and repaired.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Recovery {
    /// The directory held no store and one was made.
    pub created: bool,
    /// Episodes readable after opening.
    pub episodes: usize,
    pub segments: usize,
    /// The tail that was cut, if any.
    pub torn_tail: Option<TornTail>,
    /// Damaged regions skipped (left in the files).
    pub damaged: Vec<Damage>,
    /// Records skipped because an earlier record has the same `(actor_id, seq)`.
    pub duplicates: u64,
    /// The manifest was missing or disagreed with the segments, and was rewritten.
    pub manifest_rebuilt: bool,
    /// Episodes the manifest counted (durable at its last rewrite); more than `episodes` means
    /// damage took durable episodes.
    pub manifest_episodes: Option<u64>,
}

impl Recovery {
    /// True when nothing was cut or skipped.
    pub fn is_clean(&self) -> bool {
        self.torn_tail.is_none() && self.damaged.is_empty() && self.duplicates == 0
    }
}

impl fmt::Display for Recovery {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let how = if self.created { "created" } else { "opened" };
        write!(f, "{how} store: {} episodes in {} segments", self.episodes, self.segments)?;
        if let Some(t) = &self.torn_tail {
            write!(f, "; cut {t}")?;
        }
        for d in &self.damaged {
            write!(f, "; skipped {d}")?;
        }
        if self.duplicates > 0 {
            write!(f, "; skipped {} duplicate records", self.duplicates)?;
        }
        if self.manifest_rebuilt {
            write!(f, "; manifest rebuilt")?;
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// Byte layout

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

fn segment_header(number: u32) -> [u8; SEGMENT_HEADER_BYTES as usize] {
    let mut h = [0u8; SEGMENT_HEADER_BYTES as usize];
    h[0..4].copy_from_slice(&SEGMENT_MAGIC);
    h[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    h[8..12].copy_from_slice(&number.to_le_bytes());
    let crc = crc32fast::hash(&h[0..12]);
    h[12..16].copy_from_slice(&crc.to_le_bytes());
    h
}

enum SegmentHeader {
    Ok,
    Short,
    Bad(String),
    Version(u16),
}

fn check_segment_header(bytes: &[u8], number: u32) -> SegmentHeader {
    if bytes.len() < SEGMENT_HEADER_BYTES as usize {
        return SegmentHeader::Short;
    }
    if bytes[0..4] != SEGMENT_MAGIC {
        return SegmentHeader::Bad("bad magic".into());
    }
    if crc32fast::hash(&bytes[0..12]) != u32_at(bytes, 12) {
        return SegmentHeader::Bad("bad crc".into());
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != FORMAT_VERSION {
        return SegmentHeader::Version(version);
    }
    let got = u32_at(bytes, 8);
    if got != number {
        return SegmentHeader::Bad(format!("segment number {got} in the file of segment {number}"));
    }
    SegmentHeader::Ok
}

fn padding(len: usize) -> usize {
    len.next_multiple_of(RECORD_ALIGN as usize) - len
}

/// Bytes a record of a `len`-byte frame takes, header and padding included.
fn stride(len: usize) -> u64 {
    RECORD_HEADER_BYTES + (len + padding(len)) as u64
}

fn record_header(frame: &[u8]) -> [u8; RECORD_HEADER_BYTES as usize] {
    let mut body = crc32fast::Hasher::new();
    body.update(frame);
    body.update(&ZEROS[..padding(frame.len())]);
    let mut h = [0u8; RECORD_HEADER_BYTES as usize];
    h[0..4].copy_from_slice(&RECORD_MAGIC);
    h[4..8].copy_from_slice(&(frame.len() as u32).to_le_bytes());
    h[8..12].copy_from_slice(&body.finalize().to_le_bytes());
    let crc = crc32fast::hash(&h[0..12]);
    h[12..16].copy_from_slice(&crc.to_le_bytes());
    h
}

/// Checks the record starting at `bytes[0]`; returns the frame length when every crc matches.
fn probe(bytes: &[u8]) -> Result<usize, DamageKind> {
    let hl = RECORD_HEADER_BYTES as usize;
    if bytes.len() < hl {
        let n = bytes.len().min(4);
        return Err(if bytes[..n] == RECORD_MAGIC[..n] {
            DamageKind::Incomplete
        } else {
            DamageKind::BadMagic
        });
    }
    if bytes[0..4] != RECORD_MAGIC {
        return Err(DamageKind::BadMagic);
    }
    if crc32fast::hash(&bytes[0..12]) != u32_at(bytes, 12) {
        return Err(DamageKind::BadHeaderCrc);
    }
    let len = u32_at(bytes, 4);
    if len as usize > MAX_FRAME_BYTES {
        return Err(DamageKind::BadLength { len });
    }
    let end = stride(len as usize) as usize;
    if bytes.len() < end {
        return Err(DamageKind::Incomplete);
    }
    if crc32fast::hash(&bytes[hl..end]) != u32_at(bytes, 8) {
        return Err(DamageKind::BadBodyCrc);
    }
    Ok(len as usize)
}

/// The first offset at or after `from` (8-aligned) where a valid record starts.
fn resync(bytes: &[u8], from: usize) -> Option<usize> {
    let hl = RECORD_HEADER_BYTES as usize;
    (from..bytes.len().saturating_sub(hl - 1))
        .step_by(RECORD_ALIGN as usize)
        .find(|&at| bytes[at..at + 4] == RECORD_MAGIC && probe(&bytes[at..]).is_ok())
}

/// What a scan found in one segment besides its records.
struct SegmentScan {
    damage: Vec<Damage>,
    tail: Option<TornTail>,
}

/// Called by the scan with each record's offset and frame; returns damage for a frame it refuses,
/// or an error that ends the scan.
type OnRecord<'a> = dyn FnMut(u64, &[u8]) -> Result<Option<DamageKind>, StoreError> + 'a;

/// Walks the records of one segment (`bytes` is the whole file), calling `record(offset, frame)`
/// for each whose crcs match; `record` returns damage for frames it refuses.
fn scan_segment(
    bytes: &[u8],
    path: &Path,
    number: u32,
    last: bool,
    record: &mut OnRecord<'_>,
) -> Result<SegmentScan, StoreError> {
    let mut scan = SegmentScan { damage: Vec::new(), tail: None };
    let len = bytes.len() as u64;
    let damage = |offset: u64, bytes: u64, kind| Damage { file: path.to_path_buf(), offset, bytes, kind };
    let header_damage = match check_segment_header(bytes, number) {
        SegmentHeader::Ok => None,
        SegmentHeader::Version(got) => {
            return Err(StoreError::Version { path: path.to_path_buf(), expected: FORMAT_VERSION, got })
        }
        SegmentHeader::Short => {
            let kind = DamageKind::BadSegmentHeader { why: format!("file of {len} bytes") };
            if last && len == 0 {
                // Created just before a crash; `Store::open` writes its header.
            } else if last {
                scan.tail = Some(TornTail { file: path.to_path_buf(), offset: 0, bytes: len, kind });
            } else {
                scan.damage.push(damage(0, len, kind));
            }
            return Ok(scan);
        }
        SegmentHeader::Bad(why) => Some(DamageKind::BadSegmentHeader { why }),
    };
    let mut valid = 0usize;
    let mut at = SEGMENT_HEADER_BYTES as usize;
    while at < bytes.len() {
        match probe(&bytes[at..]) {
            Ok(frame_len) => {
                let body = at + RECORD_HEADER_BYTES as usize;
                if let Some(kind) = record(at as u64, &bytes[body..body + frame_len])? {
                    scan.damage.push(damage(at as u64, stride(frame_len), kind));
                }
                valid += 1;
                at += stride(frame_len) as usize;
            }
            Err(kind) => match resync(bytes, at + RECORD_ALIGN as usize) {
                Some(next) => {
                    scan.damage.push(damage(at as u64, (next - at) as u64, kind));
                    at = next;
                }
                None if last => {
                    let (offset, bytes) = (at as u64, len - at as u64);
                    scan.tail = Some(TornTail { file: path.to_path_buf(), offset, bytes, kind });
                    break;
                }
                None => {
                    scan.damage.push(damage(at as u64, len - at as u64, kind));
                    break;
                }
            },
        }
    }
    if let Some(kind) = header_damage {
        if last && valid == 0 {
            // A header that never became durable, with nothing readable after it.
            scan.tail = Some(TornTail { file: path.to_path_buf(), offset: 0, bytes: len, kind });
        } else {
            scan.damage.insert(0, damage(0, SEGMENT_HEADER_BYTES, kind));
        }
    }
    Ok(scan)
}

fn segment_name(number: u32) -> String {
    format!("seg-{number:06}.ocs")
}

pub(crate) fn parse_segment_name(name: &str) -> Option<u32> {
    let digits = name.strip_prefix("seg-")?.strip_suffix(".ocs")?;
    if digits.len() < 6 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Segment numbers in the directory, ascending.
fn list_segments(dir: &Path) -> Result<Vec<u32>, StoreError> {
    let mut numbers = Vec::new();
    for entry in fs::read_dir(dir).map_err(io_err("listing", dir))? {
        let entry = entry.map_err(io_err("listing", dir))?;
        if let Some(n) = entry.file_name().to_str().and_then(parse_segment_name) {
            numbers.push(n);
        }
    }
    numbers.sort_unstable();
    Ok(numbers)
}

fn map_file(file: &File, path: &Path) -> Result<Option<Mmap>, StoreError> {
    let len = file.metadata().map_err(io_err("reading the size of", path))?.len();
    if len == 0 {
        return Ok(None);
    }
    // SAFETY: segments are only appended to by the one `Store` holding the lock, never rewritten
    // in place; readers only touch bytes below the length they mapped. `Store::open` may cut a
    // torn tail that a reader mapped, which that reader never indexes (see `Dataset`).
    let map = unsafe { Mmap::map(file) }.map_err(io_err("mapping", path))?;
    Ok(Some(map))
}

fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(io_err("syncing directory", dir))
}

// ---------------------------------------------------------------------------------------------
// Manifest

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Manifest {
    pub format_version: u16,
    pub spec: EnvSpec,
    pub total_episodes: u64,
    pub sources: Vec<ManifestSource>,
    pub segments: Vec<ManifestSegment>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct ManifestSource {
    pub source: String,
    pub episodes: u64,
    pub return_sum: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct ManifestSegment {
    pub file: String,
    /// Bytes of the segment that were durable when the manifest was written.
    pub bytes: u64,
}

impl Manifest {
    /// Same counts and segments (return sums follow from the same records).
    fn agrees(&self, other: &Manifest) -> bool {
        let counts =
            |m: &Manifest| m.sources.iter().map(|s| (s.source.clone(), s.episodes)).collect::<Vec<_>>();
        self.format_version == other.format_version
            && self.spec == other.spec
            && self.total_episodes == other.total_episodes
            && self.segments == other.segments
            && counts(self) == counts(other)
    }
}

/// The manifest of `dir`, `None` when there is none.
pub(crate) fn read_manifest(dir: &Path) -> Result<Option<Manifest>, StoreError> {
    let path = dir.join(MANIFEST);
    let bytes = match fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_err("reading", &path)(e)),
    };
    #[derive(Deserialize)]
    struct Version {
        format_version: u16,
    }
    let bad = |e: serde_json::Error| StoreError::Manifest { path: path.clone(), why: e.to_string() };
    let v: Version = serde_json::from_slice(&bytes).map_err(bad)?;
    if v.format_version != FORMAT_VERSION {
        return Err(StoreError::Version { path, expected: FORMAT_VERSION, got: v.format_version });
    }
    Ok(Some(serde_json::from_slice(&bytes).map_err(bad)?))
}

fn write_manifest(dir: &Path, m: &Manifest) -> Result<(), StoreError> {
    let tmp = dir.join(MANIFEST_TMP);
    let path = dir.join(MANIFEST);
    let mut json = serde_json::to_vec_pretty(m).expect("manifest serializes");
    json.push(b'\n');
    let mut f = File::create(&tmp).map_err(io_err("creating", &tmp))?;
    f.write_all(&json).map_err(io_err("writing", &tmp))?;
    f.sync_all().map_err(io_err("syncing", &tmp))?;
    drop(f);
    fs::rename(&tmp, &path).map_err(io_err("renaming the manifest into", &path))?;
    sync_dir(dir)
}

// ---------------------------------------------------------------------------------------------
// Index

/// One record; 40 bytes.
#[derive(Debug, Clone, Copy)]
struct Entry {
    seq: u64,
    /// Position in the segment list (not the file number).
    seg: u32,
    /// Offset of the record header in the segment.
    offset: u32,
    len: u32,
    actor_id: u32,
    steps: u32,
    ret: f32,
    source: u16,
}

struct SourceStats {
    name: String,
    return_sum: f64,
    /// Positions in the index, ascending.
    episodes: Vec<u32>,
}

/// The `(actor_id, seq)` pairs seen. Actors number their episodes from 0, so per actor the set is
/// kept as "every seq below `below`" plus the few seen out of order.
#[derive(Default)]
struct SeqSet {
    below: u64,
    above: BTreeSet<u64>,
}

impl SeqSet {
    fn contains(&self, seq: u64) -> bool {
        seq < self.below || self.above.contains(&seq)
    }
    fn insert(&mut self, seq: u64) {
        if seq == self.below && seq < u64::MAX {
            self.below += 1;
            while self.below < u64::MAX && self.above.remove(&self.below) {
                self.below += 1;
            }
        } else {
            self.above.insert(seq);
        }
    }
}

#[derive(Default)]
struct Index {
    entries: Vec<Entry>,
    sources: Vec<SourceStats>,
    seen: HashMap<u32, SeqSet>,
}

impl Index {
    fn is_duplicate(&self, actor_id: u32, seq: u64) -> bool {
        self.seen.get(&actor_id).is_some_and(|s| s.contains(seq))
    }

    fn source_id(&mut self, name: &str) -> Result<u16, StoreError> {
        if let Some(i) = self.sources.iter().position(|s| s.name == name) {
            return Ok(i as u16);
        }
        if self.sources.len() > u16::MAX as usize {
            return Err(StoreError::TooManySources { limit: u16::MAX as usize + 1 });
        }
        self.sources.push(SourceStats { name: name.to_string(), return_sum: 0.0, episodes: Vec::new() });
        Ok((self.sources.len() - 1) as u16)
    }

    /// Adds a record the caller checked is no duplicate.
    fn push(&mut self, seg: usize, offset: u64, len: usize, meta: &FrameMeta) -> Result<(), StoreError> {
        let source = self.source_id(&meta.source)?;
        let i = self.entries.len() as u32;
        self.entries.push(Entry {
            seq: meta.seq,
            seg: seg as u32,
            offset: offset as u32,
            len: len as u32,
            actor_id: meta.actor_id,
            steps: meta.steps,
            ret: meta.ret,
            source,
        });
        let s = &mut self.sources[source as usize];
        s.return_sum += meta.ret as f64;
        s.episodes.push(i);
        self.seen.entry(meta.actor_id).or_default().insert(meta.seq);
        Ok(())
    }

    /// Adds the first `count` entries of `other`, whose segments start at `seg_base` in the
    /// merged segment list. No duplicate check: the members of a mixture number their episodes
    /// independently.
    fn append_from(&mut self, other: &Index, count: usize, seg_base: usize) -> Result<(), StoreError> {
        let ids = other.sources.iter().map(|s| self.source_id(&s.name)).collect::<Result<Vec<_>, _>>()?;
        for e in &other.entries[..count] {
            let source = ids[e.source as usize];
            let i = self.entries.len() as u32;
            self.entries.push(Entry { seg: e.seg + seg_base as u32, source, ..*e });
            let s = &mut self.sources[source as usize];
            s.return_sum += e.ret as f64;
            s.episodes.push(i);
        }
        Ok(())
    }

    fn entry(&self, index: usize) -> Result<Entry, StoreError> {
        self.entries.get(index).copied().ok_or(StoreError::OutOfRange { index, len: self.entries.len() })
    }

    fn meta<'a>(&'a self, index: usize, segments: &'a [Segment]) -> Option<EpisodeMeta<'a>> {
        let e = self.entries.get(index)?;
        Some(EpisodeMeta {
            source: &self.sources[e.source as usize].name,
            actor_id: e.actor_id,
            seq: e.seq,
            steps: e.steps,
            ret: e.ret,
            file: &segments[e.seg as usize].path,
            offset: e.offset as u64,
            len: e.len,
        })
    }

    fn sources(&self) -> impl Iterator<Item = SourceSummary<'_>> {
        self.sources.iter().map(|s| SourceSummary {
            name: &s.name,
            episodes: s.episodes.len() as u64,
            return_sum: s.return_sum,
        })
    }

    fn episodes_of(&self, source: &str) -> &[u32] {
        self.sources.iter().find(|s| s.name == source).map_or(&[], |s| &s.episodes)
    }

    fn manifest(&self, spec: &EnvSpec, segments: &[(String, u64)]) -> Manifest {
        Manifest {
            format_version: FORMAT_VERSION,
            spec: spec.clone(),
            total_episodes: self.entries.len() as u64,
            sources: self
                .sources
                .iter()
                .map(|s| ManifestSource {
                    source: s.name.clone(),
                    episodes: s.episodes.len() as u64,
                    return_sum: s.return_sum,
                })
                .collect(),
            segments: segments
                .iter()
                .map(|(file, bytes)| ManifestSegment { file: file.clone(), bytes: *bytes })
                .collect(),
        }
    }
}

struct Segment {
    number: u32,
    path: PathBuf,
    /// Bytes of a segment that is no longer written (0 for the one being written).
    len: u64,
    /// The whole file, for a segment that is no longer written; mapped on first read.
    map: OnceLock<Option<Mmap>>,
}

impl Segment {
    fn new(dir: &Path, number: u32) -> Segment {
        Segment { number, path: dir.join(segment_name(number)), len: 0, map: OnceLock::new() }
    }

    fn bytes(&self) -> Result<&[u8], StoreError> {
        if self.map.get().is_none() {
            let file = File::open(&self.path).map_err(io_err("opening", &self.path))?;
            let _ = self.map.set(map_file(&file, &self.path)?);
        }
        Ok(self.map.get().and_then(|m| m.as_deref()).unwrap_or(&[]))
    }
}

/// Checks the record header and body crc of a record read back, and returns its frame.
fn checked_frame<'a>(record: &'a [u8], path: &Path, offset: u64) -> Result<&'a [u8], StoreError> {
    let corrupt = |why: String| StoreError::Corrupt { path: path.to_path_buf(), offset, why };
    let len = probe(record).map_err(|k| corrupt(k.to_string()))?;
    Ok(&record[RECORD_HEADER_BYTES as usize..RECORD_HEADER_BYTES as usize + len])
}

fn decode(frame: &[u8], path: &Path, offset: u64) -> Result<Episode, StoreError> {
    Episode::decode(frame).map_err(|e| StoreError::Corrupt {
        path: path.to_path_buf(),
        offset,
        why: e.to_string(),
    })
}

/// How the scan treats the environment spec of the records it reads.
enum SpecRule<'a> {
    /// Every record must have this spec, or the load fails.
    Strict(&'a EnvSpec),
    /// Records of another spec are damage.
    Known(&'a EnvSpec),
    /// The first valid record fixes the spec.
    FromFirst,
}

/// Everything a scan of a directory found.
struct Loaded {
    spec: Option<EnvSpec>,
    segments: Vec<Segment>,
    index: Index,
    damaged: Vec<Damage>,
    tail: Option<TornTail>,
    duplicates: u64,
    /// Bytes of each segment up to the torn tail, if any.
    lengths: Vec<u64>,
}

fn load(dir: &Path, rule: SpecRule<'_>) -> Result<Loaded, StoreError> {
    let numbers = list_segments(dir)?;
    let mut spec = match rule {
        SpecRule::Strict(s) | SpecRule::Known(s) => Some(s.clone()),
        SpecRule::FromFirst => None,
    };
    let strict = matches!(rule, SpecRule::Strict(_));
    let mut out = Loaded {
        spec: None,
        segments: Vec::with_capacity(numbers.len()),
        index: Index::default(),
        damaged: Vec::new(),
        tail: None,
        duplicates: 0,
        lengths: Vec::new(),
    };
    for (pos, &number) in numbers.iter().enumerate() {
        let mut seg = Segment::new(dir, number);
        let last = pos + 1 == numbers.len();
        let file = File::open(&seg.path).map_err(io_err("opening", &seg.path))?;
        let map = map_file(&file, &seg.path)?;
        let bytes = map.as_deref().unwrap_or(&[]);
        if bytes.len() as u64 > u32::MAX as u64 {
            let why = format!("segment of {} bytes: this format's offsets reach 4 GiB", bytes.len());
            return Err(StoreError::Corrupt { path: seg.path.clone(), offset: u32::MAX as u64, why });
        }
        let (index, duplicates) = (&mut out.index, &mut out.duplicates);
        let mut record = |offset: u64, frame: &[u8]| -> Result<Option<DamageKind>, StoreError> {
            let meta = match Episode::check_frame(frame) {
                Ok(m) => m,
                Err(e) => return Ok(Some(DamageKind::Undecodable { why: e.to_string() })),
            };
            match &spec {
                None => spec = Some(meta.spec.clone()),
                Some(s) if *s != meta.spec && strict => {
                    return Err(StoreError::SpecMismatch {
                        expected: Box::new(s.clone()),
                        got: Box::new(meta.spec),
                    })
                }
                Some(s) if *s != meta.spec => {
                    return Ok(Some(DamageKind::ForeignSpec { name: meta.spec.name }))
                }
                Some(_) => {}
            }
            if index.is_duplicate(meta.actor_id, meta.seq) {
                *duplicates += 1;
            } else {
                index.push(pos, offset, frame.len(), &meta)?;
            }
            Ok(None)
        };
        let scan = scan_segment(bytes, &seg.path, number, last, &mut record)?;
        out.damaged.extend(scan.damage);
        out.lengths.push(scan.tail.as_ref().map_or(bytes.len() as u64, |t| t.offset));
        out.tail = scan.tail;
        // Keep the map of a segment that will not be written again.
        if !last {
            seg.len = bytes.len() as u64;
            let _ = seg.map.set(map);
        }
        out.segments.push(seg);
    }
    out.spec = spec;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Store

/// The writable store. One per directory (a lock file enforces it); reads work while writing.
pub struct Store {
    dir: PathBuf,
    opts: StoreOptions,
    _lock: File,
    /// Every segment; the last is the one written.
    segments: Vec<Segment>,
    active: File,
    /// Appended bytes not yet written to `active`; they start at `buf_start` in the file.
    buf: Vec<u8>,
    buf_start: u64,
    /// Length of the active segment with the buffer.
    active_len: u64,
    /// Length of the active segment at the last sync.
    synced_len: u64,
    index: Index,
    durable: usize,
    /// A segment was created since the directory was last synced.
    dir_dirty: bool,
    manifest_dirty: bool,
    manifest_at: Instant,
    failed: bool,
}

impl Store {
    /// Opens the store in `dir`, creating it if it holds none, and repairs it by the recovery
    /// rules of this module.
    pub fn open(dir: &Path, opts: StoreOptions) -> Result<(Store, Recovery), StoreError> {
        if opts.segment_bytes == 0 || opts.segment_bytes > MAX_SEGMENT_BYTES {
            return Err(StoreError::Options {
                why: format!("segment_bytes {} not in 1..={MAX_SEGMENT_BYTES}", opts.segment_bytes),
            });
        }
        if dir.join(MIXTURE).exists() {
            return Err(StoreError::Mixture {
                path: dir.to_path_buf(),
                why: "a mixture is read-only: write to one of its members, or to a new folder".into(),
            });
        }
        fs::create_dir_all(dir).map_err(io_err("creating", dir))?;
        let lock_path = dir.join(LOCK);
        let lock = OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .map_err(io_err("opening", &lock_path))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => return Err(StoreError::Locked { path: dir.to_path_buf() }),
            Err(TryLockError::Error(e)) => return Err(io_err("locking", &lock_path)(e)),
        }
        let _ = fs::remove_file(dir.join(MANIFEST_TMP));
        let manifest = read_manifest(dir)?;
        if let Some(m) = &manifest {
            if m.spec != opts.spec {
                return Err(StoreError::SpecMismatch {
                    expected: Box::new(m.spec.clone()),
                    got: Box::new(opts.spec.clone()),
                });
            }
        }
        let loaded = load(dir, SpecRule::Strict(&opts.spec))?;
        let mut segments = loaded.segments;
        let mut rec = Recovery {
            created: manifest.is_none() && segments.is_empty(),
            torn_tail: loaded.tail.clone(),
            damaged: loaded.damaged,
            duplicates: loaded.duplicates,
            manifest_episodes: manifest.as_ref().map(|m| m.total_episodes),
            ..Recovery::default()
        };

        let mut dir_dirty = false;
        if segments.is_empty() {
            segments.push(Segment::new(dir, 0));
            dir_dirty = true;
        }
        let seg = segments.last().unwrap();
        let path = seg.path.clone();
        let active = OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(&path)
            .map_err(io_err("opening", &path))?;
        let mut len = loaded.lengths.last().copied().unwrap_or(0);
        if let Some(t) = &loaded.tail {
            active.set_len(t.offset).map_err(io_err("cutting the torn tail of", &path))?;
        }
        if len < SEGMENT_HEADER_BYTES {
            // New, or its header was cut as torn: nothing readable is in it.
            active.set_len(0).map_err(io_err("truncating", &path))?;
            active.write_all_at(&segment_header(seg.number), 0).map_err(io_err("writing", &path))?;
            len = SEGMENT_HEADER_BYTES;
        }
        active.sync_data().map_err(io_err("syncing", &path))?;
        if dir_dirty {
            sync_dir(dir)?;
        }

        let index = loaded.index;
        rec.episodes = index.entries.len();
        rec.segments = segments.len();
        let store = Store {
            dir: dir.to_path_buf(),
            opts,
            _lock: lock,
            segments,
            active,
            buf: Vec::with_capacity(WRITE_BUFFER),
            buf_start: len,
            active_len: len,
            synced_len: len,
            durable: index.entries.len(),
            index,
            dir_dirty: false,
            manifest_dirty: false,
            manifest_at: Instant::now(),
            failed: false,
        };
        let fresh = store.manifest();
        if manifest.as_ref().is_none_or(|m| !m.agrees(&fresh)) {
            write_manifest(dir, &fresh)?;
            rec.manifest_rebuilt = !rec.created;
        }
        Ok((store, rec))
    }

    /// Appends one episode frame (wire bytes, already validated; `meta` is what
    /// [`Episode::check_frame`] returned for it). Nothing is durable before [`Store::sync`].
    pub fn append(&mut self, frame: &[u8], meta: &FrameMeta) -> Result<Appended, StoreError> {
        if self.failed {
            return Err(StoreError::Failed);
        }
        if meta.spec != self.opts.spec {
            return Err(StoreError::SpecMismatch {
                expected: Box::new(self.opts.spec.clone()),
                got: Box::new(meta.spec.clone()),
            });
        }
        if frame.len() > MAX_FRAME_BYTES {
            return Err(StoreError::FrameTooLarge { got: frame.len(), limit: MAX_FRAME_BYTES });
        }
        debug_assert!(
            Episode::check_frame(frame).is_ok_and(|m| m == *meta),
            "the frame does not match its metadata"
        );
        if self.index.is_duplicate(meta.actor_id, meta.seq) {
            return Ok(Appended::Duplicate);
        }
        self.index.source_id(&meta.source)?;
        let size = stride(frame.len());
        if self.active_len > SEGMENT_HEADER_BYTES && self.active_len + size > self.opts.segment_bytes {
            self.guard(Store::roll)?;
        }
        let offset = self.active_len;
        self.guard(|s| s.write_record(frame))?;
        self.index.push(self.segments.len() - 1, offset, frame.len(), meta)?;
        self.manifest_dirty = true;
        Ok(Appended::Stored)
    }

    /// Encodes and appends an episode; for tools and tests (the server has the frame already).
    pub fn append_episode(&mut self, ep: &Episode) -> Result<Appended, StoreError> {
        let meta = FrameMeta {
            spec: ep.spec.clone(),
            source: ep.source.clone(),
            actor_id: ep.actor_id,
            seq: ep.seq,
            seed: ep.seed,
            steps: ep.steps,
            ret: ep.ret(),
        };
        self.append(&ep.encode(), &meta)
    }

    /// Makes every episode appended so far durable: writes the buffer and fdatasyncs the segment
    /// (and the directory, after a new segment). Acknowledge episodes only after it returns.
    /// Rewrites the manifest when `manifest_interval` has passed.
    pub fn sync(&mut self) -> Result<(), StoreError> {
        if self.failed {
            return Err(StoreError::Failed);
        }
        self.guard(|s| {
            s.flush()?;
            if s.synced_len != s.active_len {
                let path = &s.segments.last().unwrap().path;
                s.active.sync_data().map_err(io_err("syncing", path))?;
                s.synced_len = s.active_len;
            }
            if s.dir_dirty {
                sync_dir(&s.dir)?;
                s.dir_dirty = false;
            }
            s.durable = s.index.entries.len();
            if s.manifest_dirty && s.manifest_at.elapsed() >= s.opts.manifest_interval {
                s.rewrite_manifest()?;
            }
            Ok(())
        })
    }

    /// Syncs, writes the manifest and closes the store.
    pub fn close(mut self) -> Result<(), StoreError> {
        self.sync()?;
        if self.manifest_dirty {
            self.guard(Store::rewrite_manifest)?;
        }
        Ok(())
    }

    /// True if an episode with this `(actor_id, seq)` was appended (durable after the next
    /// [`Store::sync`]).
    pub fn contains(&self, actor_id: u32, seq: u64) -> bool {
        self.index.is_duplicate(actor_id, seq)
    }

    /// Episodes made durable by the last [`Store::sync`] (or found by `open`).
    pub fn durable_count(&self) -> usize {
        self.durable
    }

    /// Episodes appended, durable or not; readable now.
    pub fn len(&self) -> usize {
        self.index.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.entries.is_empty()
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.opts.spec
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Metadata of episode `index` (in append order).
    pub fn meta(&self, index: usize) -> Option<EpisodeMeta<'_>> {
        self.index.meta(index, &self.segments)
    }

    /// Per-source counts and return sums, in order of first appearance.
    pub fn sources(&self) -> impl Iterator<Item = SourceSummary<'_>> {
        self.index.sources()
    }

    /// Indices of the episodes of `source`, ascending; empty for an unknown source.
    pub fn episodes_of(&self, source: &str) -> &[u32] {
        self.index.episodes_of(source)
    }

    /// The frame of episode `index`, crc-checked: borrowed from a mapped segment or the write
    /// buffer, or read from the segment being written.
    pub fn frame(&self, index: usize) -> Result<Cow<'_, [u8]>, StoreError> {
        let e = self.index.entry(index)?;
        let seg = &self.segments[e.seg as usize];
        let (offset, size) = (e.offset as u64, stride(e.len as usize) as usize);
        if e.seg as usize + 1 < self.segments.len() {
            let bytes = seg.bytes()?;
            let record = bytes.get(offset as usize..offset as usize + size).unwrap_or(&[]);
            return checked_frame(record, &seg.path, offset).map(Cow::Borrowed);
        }
        if offset >= self.buf_start {
            let at = (offset - self.buf_start) as usize;
            return checked_frame(&self.buf[at..at + size], &seg.path, offset).map(Cow::Borrowed);
        }
        let mut record = vec![0u8; size];
        self.active.read_exact_at(&mut record, offset).map_err(io_err("reading", &seg.path))?;
        checked_frame(&record, &seg.path, offset)?;
        record.truncate(RECORD_HEADER_BYTES as usize + e.len as usize);
        record.drain(..RECORD_HEADER_BYTES as usize);
        Ok(Cow::Owned(record))
    }

    /// Episode `index`, decoded and validated.
    pub fn episode(&self, index: usize) -> Result<Episode, StoreError> {
        let frame = self.frame(index)?;
        let e = self.index.entry(index)?;
        decode(&frame, &self.segments[e.seg as usize].path, e.offset as u64)
    }

    /// Runs a write step; any error leaves the files in an unknown state, so the store refuses
    /// further writes (reopening recovers).
    fn guard<T>(&mut self, step: impl FnOnce(&mut Store) -> Result<T, StoreError>) -> Result<T, StoreError> {
        let r = step(self);
        if r.is_err() {
            self.failed = true;
        }
        r
    }

    fn write_record(&mut self, frame: &[u8]) -> Result<(), StoreError> {
        let header = record_header(frame);
        let pad = &ZEROS[..padding(frame.len())];
        let size = stride(frame.len());
        if self.buf.len() as u64 + size > WRITE_BUFFER as u64 {
            self.flush()?;
        }
        if size > WRITE_BUFFER as u64 {
            let path = &self.segments.last().unwrap().path;
            let mut at = self.buf_start;
            for part in [&header[..], frame, pad] {
                self.active.write_all_at(part, at).map_err(io_err("writing", path))?;
                at += part.len() as u64;
            }
            self.buf_start = at;
        } else {
            self.buf.extend_from_slice(&header);
            self.buf.extend_from_slice(frame);
            self.buf.extend_from_slice(pad);
        }
        self.active_len += size;
        Ok(())
    }

    fn flush(&mut self) -> Result<(), StoreError> {
        if !self.buf.is_empty() {
            let path = &self.segments.last().unwrap().path;
            self.active.write_all_at(&self.buf, self.buf_start).map_err(io_err("writing", path))?;
            self.buf_start += self.buf.len() as u64;
            self.buf.clear();
        }
        Ok(())
    }

    /// Seals the active segment (written and synced before the next exists) and begins another.
    fn roll(&mut self) -> Result<(), StoreError> {
        self.flush()?;
        let old = self.segments.last_mut().unwrap();
        self.active.sync_data().map_err(io_err("syncing", &old.path))?;
        old.len = self.active_len;
        let next = Segment::new(&self.dir, old.number + 1);
        let file = OpenOptions::new()
            .create_new(true)
            .read(true)
            .write(true)
            .open(&next.path)
            .map_err(io_err("creating", &next.path))?;
        file.write_all_at(&segment_header(next.number), 0).map_err(io_err("writing", &next.path))?;
        self.segments.push(next);
        self.active = file;
        self.buf_start = SEGMENT_HEADER_BYTES;
        self.active_len = SEGMENT_HEADER_BYTES;
        self.synced_len = 0;
        self.dir_dirty = true;
        Ok(())
    }

    /// The manifest; called only when everything appended is durable.
    fn manifest(&self) -> Manifest {
        debug_assert_eq!(self.durable, self.index.entries.len());
        let lengths: Vec<(String, u64)> = self
            .segments
            .iter()
            .map(|s| (segment_name(s.number), if s.len > 0 { s.len } else { self.synced_len }))
            .collect();
        self.index.manifest(&self.opts.spec, &lengths)
    }

    fn rewrite_manifest(&mut self) -> Result<(), StoreError> {
        write_manifest(&self.dir, &self.manifest())?;
        self.manifest_dirty = false;
        self.manifest_at = Instant::now();
        Ok(())
    }
}

impl Drop for Store {
    /// Hands the buffer to the kernel, as a process exit would not; nothing is synced.
    fn drop(&mut self) {
        if !self.failed {
            let _ = self.flush();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Dataset

/// A read-only view of a store directory: segments memory-mapped, an index in memory (40 bytes
/// an episode), frames decoded on demand. It takes no lock and writes nothing, so it can read a
/// store that a server is writing; it sees the episodes present when it was opened.
///
/// Do not open a `Store` on a directory whose torn tail a `Dataset` may be scanning at that
/// moment: cutting the tail under the scan's map would fault it.
pub struct Dataset {
    dir: PathBuf,
    spec: EnvSpec,
    segments: Vec<Segment>,
    index: Index,
    damaged: Vec<Damage>,
    tail: Option<TornTail>,
    duplicates: u64,
    members: Vec<Member>,
    mixture: Option<String>,
}

/// One store of a dataset: the whole dataset for a plain store, one member of a mixture.
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    pub dir: PathBuf,
    /// Index in the dataset of this member's first episode.
    pub start: usize,
    pub episodes: usize,
}

/// `mixture.json`: a dataset made of the first episodes of several stores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MixtureManifest {
    pub format_version: u16,
    /// e.g. `Room-expert-expert-medium`.
    pub name: String,
    pub spec: EnvSpec,
    pub members: Vec<MixtureMember>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MixtureMember {
    /// The member store; relative to the mixture directory unless absolute.
    pub dir: PathBuf,
    /// The member's first `episodes` episodes (in file order) belong to the mixture; a member
    /// that holds fewer now was damaged or replaced, and the mixture refuses to open.
    pub episodes: u64,
}

/// The mixture manifest of `dir`, `None` when `dir` is no mixture.
pub fn read_mixture(dir: &Path) -> Result<Option<MixtureManifest>, StoreError> {
    let path = dir.join(MIXTURE);
    let bytes = match fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_err("reading", &path)(e)),
    };
    let m: MixtureManifest = serde_json::from_slice(&bytes)
        .map_err(|e| StoreError::Mixture { path: path.clone(), why: format!("unreadable: {e}") })?;
    if m.format_version != FORMAT_VERSION {
        return Err(StoreError::Version { path, expected: FORMAT_VERSION, got: m.format_version });
    }
    Ok(Some(m))
}

/// Writes `m` as the mixture manifest of `dir` (temporary file, fsync, rename).
pub fn write_mixture(dir: &Path, m: &MixtureManifest) -> Result<(), StoreError> {
    fs::create_dir_all(dir).map_err(io_err("creating", dir))?;
    let path = dir.join(MIXTURE);
    let tmp = dir.join("mixture.json.tmp");
    let mut json = serde_json::to_vec_pretty(m).expect("mixture serializes");
    json.push(b'\n');
    let mut f = File::create(&tmp).map_err(io_err("creating", &tmp))?;
    f.write_all(&json).map_err(io_err("writing", &tmp))?;
    f.sync_all().map_err(io_err("syncing", &tmp))?;
    drop(f);
    fs::rename(&tmp, &path).map_err(io_err("renaming the mixture manifest into", &path))?;
    sync_dir(dir)
}

impl Dataset {
    /// Opens a store, or a mixture of stores (a folder with `mixture.json`), read-only.
    pub fn open(dir: &Path) -> Result<Dataset, StoreError> {
        match read_mixture(dir)? {
            Some(m) => Dataset::open_mixture(dir, m),
            None => Dataset::open_store(dir),
        }
    }

    fn open_mixture(dir: &Path, m: MixtureManifest) -> Result<Dataset, StoreError> {
        let bad = |why: String| StoreError::Mixture { path: dir.to_path_buf(), why };
        if m.members.is_empty() {
            return Err(bad("it lists no member".into()));
        }
        let mut ds = Dataset {
            dir: dir.to_path_buf(),
            spec: m.spec.clone(),
            segments: Vec::new(),
            index: Index::default(),
            damaged: Vec::new(),
            tail: None,
            duplicates: 0,
            members: Vec::new(),
            mixture: Some(m.name.clone()),
        };
        for member in &m.members {
            let path = dir.join(&member.dir);
            if read_mixture(&path)?.is_some() {
                return Err(bad(format!("member {} is itself a mixture", path.display())));
            }
            let part = Dataset::open_store(&path)?;
            if part.spec != m.spec {
                return Err(StoreError::SpecMismatch {
                    expected: Box::new(m.spec.clone()),
                    got: Box::new(part.spec.clone()),
                });
            }
            if (part.len() as u64) < member.episodes {
                return Err(bad(format!(
                    "member {} holds {} episodes, the mixture takes its first {}: it was damaged or replaced",
                    path.display(),
                    part.len(),
                    member.episodes
                )));
            }
            let count = member.episodes as usize;
            let start = ds.index.entries.len();
            ds.index.append_from(&part.index, count, ds.segments.len())?;
            ds.segments.extend(part.segments);
            ds.damaged.extend(part.damaged);
            ds.tail = ds.tail.or(part.tail);
            ds.duplicates += part.duplicates;
            ds.members.push(Member { dir: path, start, episodes: count });
        }
        Ok(ds)
    }

    fn open_store(dir: &Path) -> Result<Dataset, StoreError> {
        let manifest = read_manifest(dir)?;
        let rule = manifest.as_ref().map_or(SpecRule::FromFirst, |m| SpecRule::Known(&m.spec));
        let loaded = load(dir, rule)?;
        // The last segment was scanned through a map that may include a torn tail; map it anew
        // on first read (its records are all below the tail).
        let spec = loaded.spec.ok_or(StoreError::NotAStore { path: dir.to_path_buf() })?;
        let episodes = loaded.index.entries.len();
        Ok(Dataset {
            dir: dir.to_path_buf(),
            spec,
            segments: loaded.segments,
            index: loaded.index,
            damaged: loaded.damaged,
            tail: loaded.tail,
            duplicates: loaded.duplicates,
            members: vec![Member { dir: dir.to_path_buf(), start: 0, episodes }],
            mixture: None,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The stores the episodes come from, in order: one for a plain store.
    pub fn members(&self) -> &[Member] {
        &self.members
    }

    /// The member that holds episode `index`.
    pub fn member_of(&self, index: usize) -> usize {
        self.members.partition_point(|m| m.start <= index).saturating_sub(1)
    }

    /// The mixture's name, `None` for a plain store.
    pub fn mixture(&self) -> Option<&str> {
        self.mixture.as_deref()
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    pub fn len(&self) -> usize {
        self.index.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.entries.is_empty()
    }

    pub fn segments(&self) -> usize {
        self.segments.len()
    }

    /// Metadata of episode `index` (in file order).
    pub fn meta(&self, index: usize) -> Option<EpisodeMeta<'_>> {
        self.index.meta(index, &self.segments)
    }

    /// Per-source counts and return sums, in order of first appearance.
    pub fn sources(&self) -> impl Iterator<Item = SourceSummary<'_>> {
        self.index.sources()
    }

    /// Indices of the episodes of `source`, ascending; empty for an unknown source.
    pub fn episodes_of(&self, source: &str) -> &[u32] {
        self.index.episodes_of(source)
    }

    /// The episodes of `source` among the first `limit`, in an order that does not depend on
    /// the order in which the actors' episodes happened to arrive: by episode index `seq` (the
    /// same whatever the actor count) and actor, ties (a mixture of stores) by position. Two
    /// collections of one config list the same episodes in the same order here.
    pub fn in_episode_order(&self, source: &str, limit: usize) -> Vec<u32> {
        let all = self.episodes_of(source);
        let mut pool = all[..all.partition_point(|&i| (i as usize) < limit)].to_vec();
        pool.sort_by_key(|&i| (self.meta(i as usize).map(|m| (m.seq, m.actor_id)), i));
        pool
    }

    /// The frame of episode `index`, borrowed from the map, crc-checked again.
    pub fn frame(&self, index: usize) -> Result<&[u8], StoreError> {
        let e = self.index.entry(index)?;
        let seg = &self.segments[e.seg as usize];
        let (offset, size) = (e.offset as usize, stride(e.len as usize) as usize);
        let record = seg.bytes()?.get(offset..offset + size).unwrap_or(&[]);
        checked_frame(record, &seg.path, e.offset as u64)
    }

    /// Episode `index`, decoded from the map and validated.
    pub fn episode(&self, index: usize) -> Result<Episode, StoreError> {
        let e = self.index.entry(index)?;
        decode(self.frame(index)?, &self.segments[e.seg as usize].path, e.offset as u64)
    }

    /// Damaged regions the scan skipped.
    pub fn damaged(&self) -> &[Damage] {
        &self.damaged
    }

    /// The unreadable end of the last segment, which the next `Store::open` cuts.
    pub fn torn_tail(&self) -> Option<&TornTail> {
        self.tail.as_ref()
    }

    /// Records skipped as repeats of an earlier `(actor_id, seq)`.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seq_set_keeps_every_seq_once() {
        let check = |seqs: &[u64], expected_dups: &[u64]| {
            let mut s = SeqSet::default();
            let mut dups = Vec::new();
            for &q in seqs {
                if s.contains(q) {
                    dups.push(q);
                } else {
                    s.insert(q);
                }
            }
            assert_eq!(dups, expected_dups, "seqs {seqs:?}");
        };
        check(&[0, 1, 2, 3], &[]);
        check(&[0, 1, 1, 0], &[1, 0]);
        check(&[3, 1, 0, 2, 3, 1, 4], &[3, 1]);
        check(&[5, 5, 7, 6, 0], &[5]);
        check(&[u64::MAX, u64::MAX, 0], &[u64::MAX]);
    }

    #[test]
    fn segment_names_round_trip() {
        assert_eq!(parse_segment_name(&segment_name(0)), Some(0));
        assert_eq!(parse_segment_name(&segment_name(1234567)), Some(1234567));
        assert_eq!(parse_segment_name("seg-12.ocs"), None);
        assert_eq!(parse_segment_name("seg-000001.ocs.tmp"), None);
        assert_eq!(parse_segment_name("seg-00000a.ocs"), None);
    }
}
