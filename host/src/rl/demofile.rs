//! Certified optima as a data set (`sapo demos`, `sapo train --demos-file`): the exact optimal
//! sets of many training gaps, computed once on every core and reused by every training run.
//!
//! A gap is either a **pairing** of two training shapes (named `source->target`, its `psi`
//! rebuilt from the data set) or a **generated** gap ([`generate_gaps`], stored in full). Test
//! shapes are never used for either.
//!
//! File layout (little-endian, binary because generated gaps are 354 f64 each):
//!
//! ```text
//! magic "SAPODEMO" | version u16 | M u8 | spec f64 (NaN = count mode) | fingerprint u64
//! | n u32 | entries u32 | entry* | crc32 of everything before it
//! entry: kind u8 (0 pairing, 1 generated) | pairing: name len u16 + UTF-8 bytes
//!        | generated: n f64 | set len u8 + members u8* | MG f64
//! ```
//!
//! The fingerprint ([`fingerprint`]) hashes what the optima depend on: the surrogate `U`, the
//! force bounds and every training shape. A file made from other data, for another M or spec,
//! a truncated file or one whose CRC does not match is refused with a [`DemoFileError`] naming
//! what is wrong (an input error: exit code 2).

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use rand::seq::SliceRandom;
use rand::Rng;
use rand_distr::{Distribution, Gamma};
use sapo_core::crc::Crc32;

use crate::problem::{Instance, Split};

/// The file's magic bytes.
pub const MAGIC: &[u8; 8] = b"SAPODEMO";
/// The current format version.
pub const VERSION: u16 = 1;

/// Why a demonstrations file was refused.
#[derive(Debug, thiserror::Error)]
pub enum DemoFileError {
    /// The file could not be read or written.
    #[error("demonstrations file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not a demonstrations file.
    #[error("not a sapo demonstrations file (bad magic bytes)")]
    Magic,
    /// A version this build does not read.
    #[error("demonstrations file version {0}, this build reads version {VERSION}")]
    Version(u16),
    /// The file ends early.
    #[error("demonstrations file truncated: {0}")]
    Truncated(&'static str),
    /// The checksum does not match the content.
    #[error("demonstrations file corrupted: CRC-32 {found:#010x}, content gives {computed:#010x}")]
    Crc {
        /// Stored.
        found: u32,
        /// Computed.
        computed: u32,
    },
    /// Bytes after the checksum, or a malformed entry.
    #[error("demonstrations file malformed: {0}")]
    Malformed(String),
    /// The file was made from other data.
    #[error(
        "demonstrations file made from other data (fingerprint {file:#018x}, this data set gives {data:#018x})"
    )]
    Fingerprint {
        /// In the file.
        file: u64,
        /// Of the loaded data.
        data: u64,
    },
    /// The file was made for another episode length or spec.
    #[error("demonstrations file is for {file}, this run asks for {run}")]
    Settings {
        /// In the file.
        file: String,
        /// Asked for.
        run: String,
    },
    /// A pairing the data set does not have.
    #[error(
        "demonstrations file names pairing {0}, which is not a training pairing of this data set"
    )]
    UnknownPairing(String),
}

impl DemoFileError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        DemoFileError::Io {
            path: path.display().to_string(),
            source,
        }
    }
}

/// Where a gap comes from.
#[derive(Clone, Debug, PartialEq)]
pub enum GapSource {
    /// A training pairing, `source->target`.
    Pairing(String),
    /// A generated gap (the full `psi`).
    Generated(Vec<f64>),
}

/// One certified optimum.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoEntry {
    /// The gap.
    pub gap: GapSource,
    /// The optimal set (sorted).
    pub set: Vec<u8>,
    /// Its MG, `f(set)`.
    pub mg: f64,
}

/// A demonstrations file's content.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoFile {
    /// Episode length M (the cap with a spec).
    pub actuators: usize,
    /// The spec of spec mode, if any.
    pub mg_spec: Option<f64>,
    /// [`fingerprint`] of the data it was made from.
    pub fingerprint: u64,
    /// Gap length n.
    pub n: usize,
    /// The optima.
    pub entries: Vec<DemoEntry>,
}

/// FNV-1a (64 bit), the fingerprint's hash.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) {
        for &x in b {
            self.0 ^= x as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.bytes(&x.to_bits().to_le_bytes());
        }
    }
}

/// The data's fingerprint: `U`, the bounds, and every training shape (name and coordinates).
/// Test shapes are not part of it (they never enter a demonstration).
pub fn fingerprint(inst: &Instance) -> u64 {
    let s = &inst.surrogate;
    let mut h = Fnv::new();
    h.bytes(&(s.n as u64).to_le_bytes());
    h.bytes(&(s.m as u64).to_le_bytes());
    h.f64s(&s.u);
    h.f64s(&s.lo);
    h.f64s(&s.hi);
    for shape in inst.shapes_of(Split::Train) {
        h.bytes(shape.name.as_bytes());
        h.bytes(&[0]);
        h.f64s(&shape.coords);
    }
    h.0
}

fn settings_name(m: usize, spec: Option<f64>) -> String {
    match spec {
        None => format!("M = {m}"),
        Some(s) => format!("M <= {m} with spec {s}"),
    }
}

impl DemoFile {
    /// The serialised bytes (with the trailing CRC).
    pub fn to_bytes(&self) -> Result<Vec<u8>, DemoFileError> {
        let mut b = Vec::new();
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&VERSION.to_le_bytes());
        let m = u8::try_from(self.actuators)
            .map_err(|_| DemoFileError::Malformed(format!("M = {} too large", self.actuators)))?;
        b.push(m);
        b.extend_from_slice(&self.mg_spec.unwrap_or(f64::NAN).to_le_bytes());
        b.extend_from_slice(&self.fingerprint.to_le_bytes());
        b.extend_from_slice(&(self.n as u32).to_le_bytes());
        b.extend_from_slice(&(self.entries.len() as u32).to_le_bytes());
        for e in &self.entries {
            match &e.gap {
                GapSource::Pairing(name) => {
                    b.push(0);
                    let len = u16::try_from(name.len()).map_err(|_| {
                        DemoFileError::Malformed(format!("pairing name {name} too long"))
                    })?;
                    b.extend_from_slice(&len.to_le_bytes());
                    b.extend_from_slice(name.as_bytes());
                }
                GapSource::Generated(psi) => {
                    if psi.len() != self.n {
                        return Err(DemoFileError::Malformed(format!(
                            "generated gap of length {}, expected {}",
                            psi.len(),
                            self.n
                        )));
                    }
                    b.push(1);
                    for v in psi {
                        b.extend_from_slice(&v.to_le_bytes());
                    }
                }
            }
            b.push(e.set.len() as u8);
            b.extend_from_slice(&e.set);
            b.extend_from_slice(&e.mg.to_le_bytes());
        }
        let mut c = Crc32::new();
        c.update(&b);
        b.extend_from_slice(&c.finish().to_le_bytes());
        Ok(b)
    }

    /// Parses a file's bytes (format, version, CRC and entry shapes; not the data match).
    pub fn from_bytes(bytes: &[u8]) -> Result<DemoFile, DemoFileError> {
        if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
            if bytes.len() < MAGIC.len() && MAGIC.starts_with(bytes) {
                return Err(DemoFileError::Truncated("in the magic bytes"));
            }
            return Err(DemoFileError::Magic);
        }
        let mut r = Reader {
            b: bytes,
            at: MAGIC.len(),
        };
        let version = u16::from_le_bytes(r.take::<2>("in the header")?);
        if version != VERSION {
            return Err(DemoFileError::Version(version));
        }
        let m = r.take::<1>("in the header")?[0] as usize;
        let spec = f64::from_le_bytes(r.take::<8>("in the header")?);
        let fingerprint = u64::from_le_bytes(r.take::<8>("in the header")?);
        let n = u32::from_le_bytes(r.take::<4>("in the header")?) as usize;
        let count = u32::from_le_bytes(r.take::<4>("in the header")?) as usize;
        // Every entry takes at least 12 bytes: a count larger than the file is a truncation.
        if count > bytes.len() / 12 {
            return Err(DemoFileError::Truncated(
                "fewer entries than the header says",
            ));
        }
        let mut entries = Vec::with_capacity(count);
        for k in 0..count {
            let what = "in an entry";
            let gap = match r.take::<1>(what)?[0] {
                0 => {
                    let len = u16::from_le_bytes(r.take::<2>(what)?) as usize;
                    let name = std::str::from_utf8(r.slice(len, what)?)
                        .map_err(|_| {
                            DemoFileError::Malformed(format!("entry {k}: pairing name not UTF-8"))
                        })?
                        .to_string();
                    GapSource::Pairing(name)
                }
                1 => {
                    let raw = r.slice(n * 8, what)?;
                    GapSource::Generated(
                        raw.chunks_exact(8)
                            .map(|c| {
                                let mut a = [0u8; 8];
                                a.copy_from_slice(c);
                                f64::from_le_bytes(a)
                            })
                            .collect(),
                    )
                }
                other => {
                    return Err(DemoFileError::Malformed(format!(
                        "entry {k}: unknown kind {other}"
                    )))
                }
            };
            let len = r.take::<1>(what)?[0] as usize;
            let set = r.slice(len, what)?.to_vec();
            let mg = f64::from_le_bytes(r.take::<8>(what)?);
            entries.push(DemoEntry { gap, set, mg });
        }
        let body = r.at;
        let found = u32::from_le_bytes(r.take::<4>("in the checksum")?);
        let mut c = Crc32::new();
        c.update(&bytes[..body]);
        if c.finish() != found {
            return Err(DemoFileError::Crc {
                found,
                computed: c.finish(),
            });
        }
        if r.at != bytes.len() {
            return Err(DemoFileError::Malformed(format!(
                "{} bytes after the checksum",
                bytes.len() - r.at
            )));
        }
        // Content checks once the bytes are known to be intact.
        for (k, e) in entries.iter().enumerate() {
            let sorted = e.set.windows(2).all(|w| w[0] < w[1]);
            if !sorted || e.set.len() > m || !e.mg.is_finite() || e.mg < 0.0 {
                return Err(DemoFileError::Malformed(format!(
                    "entry {k}: set {:?} with MG {} is not a sorted set of at most {m} actuators with a finite MG",
                    e.set, e.mg
                )));
            }
        }
        Ok(DemoFile {
            actuators: m,
            mg_spec: if spec.is_nan() { None } else { Some(spec) },
            fingerprint,
            n,
            entries,
        })
    }

    /// Writes the file.
    pub fn save(&self, path: &Path) -> Result<(), DemoFileError> {
        std::fs::write(path, self.to_bytes()?).map_err(|e| DemoFileError::io(path, e))
    }

    /// Reads a file.
    pub fn load(path: &Path) -> Result<DemoFile, DemoFileError> {
        let bytes = std::fs::read(path).map_err(|e| DemoFileError::io(path, e))?;
        DemoFile::from_bytes(&bytes)
    }

    /// Refuses a file made from other data or for other settings, or with an entry the data
    /// set cannot place (an unknown pairing, a member outside the actuators).
    pub fn check_against(
        &self,
        inst: &Instance,
        actuators: usize,
        mg_spec: Option<f64>,
    ) -> Result<(), DemoFileError> {
        if self.actuators != actuators || self.mg_spec != mg_spec {
            return Err(DemoFileError::Settings {
                file: settings_name(self.actuators, self.mg_spec),
                run: settings_name(actuators, mg_spec),
            });
        }
        self.check_data(inst)
    }

    /// Refuses a file that cannot give the *prefix* targets of a count-mode run of `actuators`
    /// (`sapo train --prefix-demos-file`): it must hold optimal sets of fewer actuators (count
    /// mode, M' < M) or the smallest sets meeting a spec with the run's cap (spec mode, M),
    /// made from the same data.
    pub fn check_prefix_against(
        &self,
        inst: &Instance,
        actuators: usize,
    ) -> Result<(), DemoFileError> {
        let fits = match self.mg_spec {
            None => self.actuators < actuators,
            Some(_) => self.actuators == actuators,
        };
        if !fits {
            return Err(DemoFileError::Settings {
                file: settings_name(self.actuators, self.mg_spec),
                run: format!(
                    "prefix targets of M = {actuators} (count-mode optima of fewer actuators, or spec-mode optima with at most {actuators})"
                ),
            });
        }
        self.check_data(inst)
    }

    /// The data checks of [`Self::check_against`]: fingerprint, gap length, pairings, members.
    fn check_data(&self, inst: &Instance) -> Result<(), DemoFileError> {
        let data = fingerprint(inst);
        if self.fingerprint != data {
            return Err(DemoFileError::Fingerprint {
                file: self.fingerprint,
                data,
            });
        }
        if self.n != inst.surrogate.n {
            return Err(DemoFileError::Malformed(format!(
                "gap length {} but the data set's is {}",
                self.n, inst.surrogate.n
            )));
        }
        let names: std::collections::HashSet<String> = inst
            .training_pairings()
            .into_iter()
            .map(|p| p.name)
            .collect();
        for e in &self.entries {
            if let GapSource::Pairing(name) = &e.gap {
                if !names.contains(name) {
                    return Err(DemoFileError::UnknownPairing(name.clone()));
                }
            }
            if e.set.iter().any(|&a| a as usize >= inst.surrogate.m) {
                return Err(DemoFileError::Malformed(format!(
                    "set {:?} names an actuator outside 0..{}",
                    e.set, inst.surrogate.m
                )));
            }
        }
        Ok(())
    }
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn slice(&mut self, len: usize, what: &'static str) -> Result<&'a [u8], DemoFileError> {
        let end = self
            .at
            .checked_add(len)
            .filter(|&e| e <= self.b.len())
            .ok_or(DemoFileError::Truncated(what))?;
        let s = &self.b[self.at..end];
        self.at = end;
        Ok(s)
    }
    fn take<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], DemoFileError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.slice(N, what)?);
        Ok(a)
    }
}

/// Maps `f` over `0..len` on `threads` threads (results in index order); `tick` is called
/// (from the workers) with the number finished so far.
pub fn par_map<T: Send, E: Send>(
    len: usize,
    threads: usize,
    f: &(dyn Fn(usize) -> Result<T, E> + Sync),
    tick: &(dyn Fn(usize) + Sync),
) -> Result<Vec<T>, ParError<E>> {
    let threads = threads.clamp(1, len.max(1));
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let results = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= len {
                            break;
                        }
                        let r = f(i);
                        let failed = r.is_err();
                        done.push((i, r));
                        tick(finished.fetch_add(1, Ordering::Relaxed) + 1);
                        if failed {
                            // Stop the others early: the first error is reported.
                            next.store(len, Ordering::Relaxed);
                            break;
                        }
                    }
                    done
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join()).collect::<Vec<_>>()
    });
    let mut slots: Vec<Option<T>> = (0..len).map(|_| None).collect();
    for r in results {
        for (i, res) in r.map_err(|_| ParError::Panicked)? {
            slots[i] = Some(res.map_err(ParError::Failed)?);
        }
    }
    slots
        .into_iter()
        .map(|s| s.ok_or(ParError::Panicked))
        .collect()
}

/// Why [`par_map`] failed.
#[derive(Debug)]
pub enum ParError<E> {
    /// A call returned an error.
    Failed(E),
    /// A worker panicked (or stopped before finishing).
    Panicked,
}

/// Settings of the gap generator ([`generate_gaps`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GenConfig {
    /// Shapes mixed on each side of a generated gap.
    pub mix: usize,
    /// Dirichlet concentration of the mixing weights (1 = uniform on the simplex).
    pub alpha: f64,
}

impl Default for GenConfig {
    fn default() -> Self {
        GenConfig { mix: 3, alpha: 1.0 }
    }
}

/// `count` generated gaps in the span of the training shapes' variation, never a test shape.
///
/// Each gap is the difference of two random convex combinations (Dirichlet weights) of `mix`
/// distinct training shapes each (disjoint sides), i.e. a random combination of the training
/// pairings' gaps `s_i - s_j` whose coefficients sum to zero like a real pairing's; it is then
/// scaled so that its MG equals the initial MG of a training pairing drawn at random, which
/// reproduces the initial-MG distribution of the real pairings (averaging shrinks the raw
/// deviations). With `mix = 1` the generator returns real pairings (possibly rescaled).
pub fn generate_gaps<R: Rng>(
    inst: &Instance,
    pairings_mg: &[f64],
    count: usize,
    cfg: GenConfig,
    rng: &mut R,
) -> Result<Vec<Vec<f64>>, crate::Error> {
    let shapes = inst.shapes_of(Split::Train);
    if cfg.mix == 0 || 2 * cfg.mix > shapes.len() {
        return Err(crate::Error::Input(format!(
            "--gen-mix must be in 1..={} (two disjoint groups of the {} training shapes)",
            shapes.len() / 2,
            shapes.len()
        )));
    }
    if !(cfg.alpha.is_finite() && cfg.alpha > 0.0) {
        return Err(crate::Error::Input(format!(
            "--gen-alpha must be positive, got {}",
            cfg.alpha
        )));
    }
    if pairings_mg.is_empty() {
        return Err(crate::Error::Input(
            "no training pairing to take the initial-MG distribution from".into(),
        ));
    }
    let gamma =
        Gamma::new(cfg.alpha, 1.0).map_err(|e| crate::Error::Input(format!("--gen-alpha: {e}")))?;
    let n = inst.surrogate.n;
    let mut idx: Vec<usize> = (0..shapes.len()).collect();
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        idx.shuffle(rng);
        let mut g = vec![0.0; n];
        for (side, sign) in [(0usize, 1.0f64), (1, -1.0)] {
            let members = &idx[side * cfg.mix..(side + 1) * cfg.mix];
            let w: Vec<f64> = members.iter().map(|_| gamma.sample(rng)).collect();
            let total: f64 = w.iter().sum();
            if total <= 0.0 || !total.is_finite() {
                continue;
            }
            for (&s, &wi) in members.iter().zip(&w) {
                let c = sign * wi / total;
                for (gi, &x) in g.iter_mut().zip(&shapes[s].coords) {
                    *gi += c * x;
                }
            }
        }
        let mg = g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if mg <= 0.0 || !mg.is_finite() {
            continue;
        }
        let target = pairings_mg[rng.gen_range(0..pairings_mg.len())];
        let s = target / mg;
        g.iter_mut().for_each(|v| *v *= s);
        out.push(g);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> DemoFile {
        DemoFile {
            actuators: 3,
            mg_spec: None,
            fingerprint: 0x1234,
            n: 2,
            entries: vec![
                DemoEntry {
                    gap: GapSource::Pairing("A->B".into()),
                    set: vec![0, 4, 7],
                    mg: 0.5,
                },
                DemoEntry {
                    gap: GapSource::Generated(vec![0.25, -1.0]),
                    set: vec![1, 2, 3],
                    mg: 0.125,
                },
            ],
        }
    }

    #[test]
    fn round_trip_and_every_truncation_is_refused() -> Result<(), DemoFileError> {
        let f = sample();
        let b = f.to_bytes()?;
        assert_eq!(DemoFile::from_bytes(&b)?, f);
        for len in 0..b.len() {
            let e = DemoFile::from_bytes(&b[..len]).unwrap_err();
            assert!(
                matches!(e, DemoFileError::Truncated(_)),
                "length {len}: {e}"
            );
        }
        Ok(())
    }

    #[test]
    fn flipped_bits_and_other_versions_are_refused() -> Result<(), DemoFileError> {
        let b = sample().to_bytes()?;
        for at in MAGIC.len() + 2..b.len() {
            let mut c = b.clone();
            c[at] ^= 0x10;
            assert!(DemoFile::from_bytes(&c).is_err(), "flip at {at} accepted");
        }
        let mut v = b.clone();
        v[8] = 9;
        assert!(matches!(
            DemoFile::from_bytes(&v),
            Err(DemoFileError::Version(9))
        ));
        let mut m = b.clone();
        m[0] = b'X';
        assert!(matches!(
            DemoFile::from_bytes(&m),
            Err(DemoFileError::Magic)
        ));
        let mut extra = b;
        extra.push(0);
        assert!(matches!(
            DemoFile::from_bytes(&extra),
            Err(DemoFileError::Malformed(_))
        ));
        Ok(())
    }
}
