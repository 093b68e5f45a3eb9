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
    /// A file was refused (the inner error says why).
    #[error("{path}: {source}")]
    InFile {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: Box<DemoFileError>,
    },
    /// An entry's MG is not the max gap of its set on this data (the LP gives another).
    #[error("demonstrations file entry {entry}: MG {file} recorded, the set's LP gives {lp}")]
    WrongMg {
        /// The entry.
        entry: String,
        /// Recorded.
        file: f64,
        /// Computed.
        lp: f64,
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

/// The largest gap value an entry may hold (inches): the data sets' limit on displacements.
pub const MAX_GAP: f64 = 1e4;

/// How an error names entry `k`: its index and its pairing, or its number among the generated
/// gaps.
fn entry_name(k: usize, gap: &GapSource) -> String {
    match gap {
        GapSource::Pairing(name) => format!("entry {k} (pairing {name})"),
        GapSource::Generated(_) => format!("entry {k} (a generated gap)"),
    }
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
        let file = DemoFile {
            actuators: m,
            mg_spec: if spec.is_nan() { None } else { Some(spec) },
            fingerprint,
            n,
            entries,
        };
        // Content checks once the bytes are known to be intact.
        file.check_content()?;
        Ok(file)
    }

    /// Refuses content no solver writes, naming the entry: a spec that is not a positive gap,
    /// a set that is not sorted, has a member twice, has another size than M in count mode (at
    /// most M in spec mode, fewer only when its MG meets the spec), an MG that is not a positive
    /// gap within the data limits ([`MAX_GAP`]), a generated gap with a non-finite value, one
    /// beyond the limits or all zero, and an entry that repeats an earlier one's gap.
    pub fn check_content(&self) -> Result<(), DemoFileError> {
        let m = self.actuators;
        if m == 0 {
            return Err(DemoFileError::Malformed("M = 0".into()));
        }
        if let Some(s) = self.mg_spec {
            if !(s.is_finite() && s > 0.0 && s <= MAX_GAP) {
                return Err(DemoFileError::Malformed(format!(
                    "spec {s:e} is not a positive gap of at most {MAX_GAP:e}"
                )));
            }
        }
        let mut seen_pairings = std::collections::HashMap::new();
        let mut seen_gaps = std::collections::HashMap::new();
        for (k, e) in self.entries.iter().enumerate() {
            let at = || entry_name(k, &e.gap);
            let sorted = e.set.windows(2).all(|w| w[0] < w[1]);
            if !sorted {
                return Err(DemoFileError::Malformed(format!(
                    "{}: set {:?} is not a sorted set of distinct actuators",
                    at(),
                    e.set
                )));
            }
            let size_ok = match self.mg_spec {
                None => e.set.len() == m,
                Some(spec) => e.set.len() == m || (e.set.len() < m && e.mg <= spec),
            };
            if !size_ok {
                return Err(DemoFileError::Malformed(format!(
                    "{}: set {:?} has {} members, the file is for {}",
                    at(),
                    e.set,
                    e.set.len(),
                    settings_name(m, self.mg_spec)
                )));
            }
            if !(e.mg.is_finite() && e.mg > 0.0 && e.mg <= MAX_GAP) {
                return Err(DemoFileError::Malformed(format!(
                    "{}: MG {:e} is not a positive gap of at most {MAX_GAP:e}",
                    at(),
                    e.mg
                )));
            }
            match &e.gap {
                GapSource::Pairing(name) => {
                    if let Some(first) = seen_pairings.insert(name.as_str(), k) {
                        return Err(DemoFileError::Malformed(format!(
                            "{}: the same pairing as entry {first}",
                            at()
                        )));
                    }
                }
                GapSource::Generated(psi) => {
                    if let Some((i, v)) = psi
                        .iter()
                        .enumerate()
                        .find(|(_, v)| !(v.is_finite() && v.abs() <= MAX_GAP))
                    {
                        return Err(DemoFileError::Malformed(format!(
                            "{}: value {i} of the gap is {v:e}, not a finite gap of at most {MAX_GAP:e}",
                            at()
                        )));
                    }
                    if psi.iter().all(|v| *v == 0.0) {
                        return Err(DemoFileError::Malformed(format!(
                            "{}: the gap is zero everywhere",
                            at()
                        )));
                    }
                    let key: Vec<u64> = psi.iter().map(|v| v.to_bits()).collect();
                    if let Some(first) = seen_gaps.insert(key, k) {
                        return Err(DemoFileError::Malformed(format!(
                            "{}: the same gap as entry {first}",
                            at()
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// Writes the file.
    pub fn save(&self, path: &Path) -> Result<(), DemoFileError> {
        std::fs::write(path, self.to_bytes()?).map_err(|e| DemoFileError::io(path, e))
    }

    /// Reads a file; an error names it.
    pub fn load(path: &Path) -> Result<DemoFile, DemoFileError> {
        let bytes = std::fs::read(path).map_err(|e| DemoFileError::io(path, e))?;
        DemoFile::from_bytes(&bytes).map_err(|e| DemoFileError::InFile {
            path: path.display().to_string(),
            source: Box::new(e),
        })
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
        let psi_of: std::collections::HashMap<String, Vec<f64>> = inst
            .training_pairings()
            .into_iter()
            .map(|p| (p.name, p.psi))
            .collect();
        let plant = inst
            .surrogate
            .plant()
            .map_err(|e| DemoFileError::Malformed(format!("plant: {e}")))?;
        let mut lp = Box::new(sapo_core::lp::LpSolver::<f64>::new());
        for (k, e) in self.entries.iter().enumerate() {
            let psi = match &e.gap {
                GapSource::Pairing(name) => {
                    if !names.contains(name) {
                        return Err(DemoFileError::UnknownPairing(name.clone()));
                    }
                    match psi_of.get(name) {
                        Some(p) => p.as_slice(),
                        None => return Err(DemoFileError::UnknownPairing(name.clone())),
                    }
                }
                GapSource::Generated(psi) => psi.as_slice(),
            };
            if e.set.iter().any(|&a| a as usize >= inst.surrogate.m) {
                return Err(DemoFileError::Malformed(format!(
                    "{}: set {:?} names an actuator outside 0..{}",
                    entry_name(k, &e.gap),
                    e.set,
                    inst.surrogate.m
                )));
            }
            // The recorded MG is the set's LP optimum on this data (the same f64 solver).
            let lp_mg = if e.set.is_empty() {
                psi.iter().fold(0.0f64, |a, v| a.max(v.abs()))
            } else {
                lp.solve(&plant, psi, &e.set).map_err(|err| {
                    DemoFileError::Malformed(format!("{}: LP: {err}", entry_name(k, &e.gap)))
                })?;
                lp.mg()
            };
            if (lp_mg - e.mg).abs() > 1e-9 * e.mg.abs().max(lp_mg.abs()) + 1e-12 {
                return Err(DemoFileError::WrongMg {
                    entry: entry_name(k, &e.gap),
                    file: e.mg,
                    lp: lp_mg,
                });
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

/// Dirichlet weights of one side of a generated gap.
///
/// For `alpha >= 1` they are Gamma(alpha) draws over their sum (the generator's weights since
/// it was written). Below 1 a Gamma(alpha) draw underflows to zero for small `alpha` (every
/// draw of `alpha = 1e-300` is 0), which dropped a whole side of the gap or, with both sides
/// zero, retried for ever; there the draws are made in log space, `ln G = ln G' + ln(U) /
/// alpha` with `G' ~ Gamma(alpha + 1)` and `U` uniform (Marsaglia and Tsang's boost), and
/// normalised by their largest, so the weights always sum to 1 (the limit `alpha -> 0` puts all
/// the weight on one shape per side: a rescaled real pairing).
struct Dirichlet {
    alpha: f64,
    gamma: Gamma<f64>,
}

impl Dirichlet {
    fn new(alpha: f64) -> Result<Self, crate::Error> {
        let shape = if alpha >= 1.0 { alpha } else { alpha + 1.0 };
        let gamma =
            Gamma::new(shape, 1.0).map_err(|e| crate::Error::Input(format!("--gen-alpha: {e}")))?;
        Ok(Dirichlet { alpha, gamma })
    }

    fn sample<R: Rng>(&self, k: usize, rng: &mut R) -> Vec<f64> {
        if self.alpha >= 1.0 {
            let w: Vec<f64> = (0..k).map(|_| self.gamma.sample(rng)).collect();
            let total: f64 = w.iter().sum();
            return w.into_iter().map(|x| x / total).collect();
        }
        let logs: Vec<f64> = (0..k)
            .map(|_| {
                let g: f64 = self.gamma.sample(rng);
                // `gen` is in [0, 1): 1 - u is in (0, 1], so its log is finite.
                let u: f64 = 1.0 - rng.gen::<f64>();
                g.ln() + u.ln() / self.alpha
            })
            .collect();
        let top = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if !top.is_finite() {
            // Every draw underflowed even in log space (not seen): equal weights.
            return vec![1.0 / k as f64; k];
        }
        let w: Vec<f64> = logs.iter().map(|l| (l - top).exp()).collect();
        let total: f64 = w.iter().sum();
        w.into_iter().map(|x| x / total).collect()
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
    let dirichlet = Dirichlet::new(cfg.alpha)?;
    let n = inst.surrogate.n;
    let mut idx: Vec<usize> = (0..shapes.len()).collect();
    let mut out = Vec::with_capacity(count);
    // A draw is retried only when its two sides are the same shape (a zero gap); the data
    // checks refuse identical training shapes, so this bound is never reached on real data.
    let mut zero_gaps = 0usize;
    while out.len() < count {
        idx.shuffle(rng);
        let mut g = vec![0.0; n];
        for (side, sign) in [(0usize, 1.0f64), (1, -1.0)] {
            let members = &idx[side * cfg.mix..(side + 1) * cfg.mix];
            let w = dirichlet.sample(members.len(), rng);
            for (&s, &wi) in members.iter().zip(&w) {
                let c = sign * wi;
                for (gi, &x) in g.iter_mut().zip(&shapes[s].coords) {
                    *gi += c * x;
                }
            }
        }
        let mg = g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        if mg <= 0.0 || !mg.is_finite() {
            zero_gaps += 1;
            if zero_gaps > 1000 + 10 * count {
                return Err(crate::Error::Input(format!(
                    "the generator gave {zero_gaps} zero gaps: the training shapes do not differ"
                )));
            }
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
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Read from the file the generator of commit cfc0f69 wrote (before the log-space draws).
    const PINNED_ALPHA1: &str = "1.015260987395e-1 2.431508799985e1";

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

    /// The error of `f` written with a valid CRC and read back.
    fn refusal(f: &DemoFile) -> String {
        let b = f.to_bytes().expect("serialises");
        match DemoFile::from_bytes(&b) {
            Ok(_) => panic!("accepted: {f:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn content_no_solver_writes_is_refused_naming_the_entry() {
        // On main each of these was accepted behind a valid CRC (a NaN was caught later by the
        // trainer, naming no file).
        let base = DemoFile {
            actuators: 3,
            mg_spec: None,
            fingerprint: 1,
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
        };
        assert!(DemoFile::from_bytes(&base.to_bytes().unwrap()).is_ok());
        let with = |k: usize, e: DemoEntry| {
            let mut f = base.clone();
            f.entries[k] = e;
            f
        };
        let gen = |psi: Vec<f64>| DemoEntry {
            gap: GapSource::Generated(psi),
            set: vec![1, 2, 3],
            mg: 0.125,
        };
        for (psi, what) in [
            (vec![f64::NAN, 1.0], "value 0 of the gap is NaN"),
            (vec![1e300, 1.0], "value 0 of the gap is 1e300"),
            (vec![0.5, 1e5], "value 1 of the gap is 1e5"),
            (vec![0.0, 0.0], "zero everywhere"),
        ] {
            let e = refusal(&with(1, gen(psi)));
            assert!(
                e.contains("entry 1 (a generated gap)") && e.contains(what),
                "{e}"
            );
        }
        let set = |set: Vec<u8>, mg: f64| DemoEntry {
            gap: GapSource::Pairing("A->B".into()),
            set,
            mg,
        };
        for (entry, what) in [
            (set(vec![], 0.5), "has 0 members, the file is for M = 3"),
            (set(vec![0, 4], 0.5), "has 2 members"),
            (set(vec![4, 0, 7], 0.5), "not a sorted set"),
            (set(vec![0, 4, 4], 0.5), "not a sorted set"),
            (set(vec![0, 4, 7], 0.0), "MG 0e0 is not a positive gap"),
            (set(vec![0, 4, 7], 1e300), "MG 1e300 is not a positive gap"),
            (set(vec![0, 4, 7], f64::NAN), "MG NaN"),
        ] {
            let e = refusal(&with(0, entry));
            assert!(
                e.contains("entry 0 (pairing A->B)") && e.contains(what),
                "{e}"
            );
        }
        // Duplicates: the same pairing, the same generated gap.
        let mut dup = base.clone();
        dup.entries.push(base.entries[0].clone());
        let e = refusal(&dup);
        assert!(
            e.contains("entry 2 (pairing A->B): the same pairing as entry 0"),
            "{e}"
        );
        let mut dup = base.clone();
        dup.entries.push(base.entries[1].clone());
        let e = refusal(&dup);
        assert!(
            e.contains("entry 2 (a generated gap): the same gap as entry 1"),
            "{e}"
        );
        // Spec mode: fewer than M only when the spec is met.
        let spec = DemoFile {
            mg_spec: Some(0.2),
            entries: vec![set(vec![0, 4], 0.1)],
            ..base.clone()
        };
        assert!(DemoFile::from_bytes(&spec.to_bytes().unwrap()).is_ok());
        let e = refusal(&DemoFile {
            entries: vec![set(vec![0, 4], 0.3)],
            ..spec
        });
        assert!(
            e.contains("has 2 members, the file is for M <= 3 with spec 0.2"),
            "{e}"
        );
    }

    #[test]
    fn tiny_dirichlet_concentrations_mix_both_sides_and_terminate() {
        let inst = crate::builtin::instance(&crate::builtin::BuiltinConfig::default()).unwrap();
        let initial: Vec<f64> = inst
            .training_pairings()
            .iter()
            .map(|p| p.psi.iter().fold(0.0f64, |a, v| a.max(v.abs())))
            .collect();
        let shapes: Vec<Vec<f64>> = inst
            .shapes_of(Split::Train)
            .iter()
            .map(|s| s.coords.clone())
            .collect();
        let cos = |a: &[f64], b: &[f64]| {
            let d: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
            let na: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
            let nb: f64 = b.iter().map(|x| x * x).sum::<f64>().sqrt();
            d / (na * nb)
        };
        // On main 1e-300 looped for ever (every Gamma draw underflowed to 0) and 0.001 dropped
        // a side in 6 of 40 gaps, which were then a rescaled whole shape.
        for alpha in [1e-300, 1e-3, 0.3] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
            let cfg = GenConfig { mix: 3, alpha };
            let gaps = generate_gaps(&inst, &initial, 40, cfg, &mut rng).unwrap();
            assert_eq!(gaps.len(), 40);
            for g in &gaps {
                assert!(g.iter().all(|v| v.is_finite()));
                let worst = shapes.iter().map(|s| cos(g, s).abs()).fold(0.0, f64::max);
                assert!(
                    worst < 0.999,
                    "alpha {alpha}: a gap is a whole shape ({worst})"
                );
            }
        }
    }

    #[test]
    fn the_generator_at_alpha_one_is_the_one_the_committed_files_were_made_with() {
        // The weights of alpha >= 1 are drawn and normalised as before the log-space draws
        // were added: the first two generated gaps of `sapo demos --pairings 80 --generated
        // 40 --seed 2` on the built-in model (the pairings are shuffled first), pinned.
        let inst = crate::builtin::instance(&crate::builtin::BuiltinConfig::default()).unwrap();
        let mut pairings = inst.training_pairings();
        let initial: Vec<f64> = pairings
            .iter()
            .map(|p| p.psi.iter().fold(0.0f64, |a, v| a.max(v.abs())))
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        pairings.shuffle(&mut rng);
        let g = generate_gaps(&inst, &initial, 2, GenConfig::default(), &mut rng).unwrap();
        let sum: f64 = g[1].iter().sum();
        assert_eq!(
            format!("{:.12e} {sum:.12e}", g[0][0]),
            PINNED_ALPHA1,
            "{:?}",
            &g[0][..4]
        );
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
