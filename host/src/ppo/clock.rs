//! What a training budget is measured in: wall-clock time, or the CPU time of the process.
//!
//! The paper compares methods at equal wall time on a dedicated machine. On a machine shared
//! with other jobs, wall time measures the scheduler as much as the method: two runs made at
//! different moments get different amounts of CPU for the same wall budget. CPU time (user +
//! system, all threads of this process) is the fair measure there.
//!
//! CPU time is read from `/proc/self/stat` (fields `utime` and `stime`, in the kernel's
//! fixed user-space tick of 1/100 s), so it exists on Linux only, at 10 ms resolution; a
//! budget of seconds is unaffected by that.

use serde::{Deserialize, Serialize};
use std::time::Instant;

/// The time base of a budget and of the `wall_s` columns.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum TimeBase {
    /// Elapsed real time.
    #[default]
    Wall,
    /// CPU time of this process (Linux).
    Cpu,
}

/// User-space clock ticks per second of `/proc/*/stat` (`USER_HZ`, 100 on every Linux ABI).
const USER_HZ: f64 = 100.0;

/// CPU time (user + system) of this process so far in seconds, or `None` where
/// `/proc/self/stat` cannot be read or parsed.
pub fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may contain spaces: split after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    // After the name: state (3), ..., utime (14), stime (15).
    let utime: f64 = fields.nth(11)?.parse().ok()?;
    let stime: f64 = fields.next()?.parse().ok()?;
    Some((utime + stime) / USER_HZ)
}

/// A reading of one time base.
#[derive(Clone, Copy, Debug)]
enum Mark {
    Wall(Instant),
    Cpu(f64),
}

/// A pausable stopwatch on a [`TimeBase`].
#[derive(Clone, Debug)]
pub struct Stopwatch {
    base: TimeBase,
    acc: f64,
    since: Option<Mark>,
}

impl Stopwatch {
    /// A running stopwatch, or `None` when the time base is unavailable (CPU time off Linux).
    pub fn started(base: TimeBase) -> Option<Stopwatch> {
        let mut s = Stopwatch {
            base,
            acc: 0.0,
            since: None,
        };
        s.since = Some(s.mark()?);
        Some(s)
    }

    fn mark(&self) -> Option<Mark> {
        match self.base {
            TimeBase::Wall => Some(Mark::Wall(Instant::now())),
            TimeBase::Cpu => process_cpu_s().map(Mark::Cpu),
        }
    }

    fn since_mark(&self, m: Mark) -> f64 {
        match (m, self.mark()) {
            (Mark::Wall(t), _) => t.elapsed().as_secs_f64(),
            (Mark::Cpu(c), Some(Mark::Cpu(now))) => (now - c).max(0.0),
            // The reading worked at the start; treat a later failure as no time passing.
            (Mark::Cpu(_), _) => 0.0,
        }
    }

    /// Stops accumulating (no-op when paused).
    pub fn pause(&mut self) {
        if let Some(m) = self.since.take() {
            self.acc += self.since_mark(m);
        }
    }

    /// Accumulates again (no-op when running).
    pub fn resume(&mut self) {
        if self.since.is_none() {
            self.since = self.mark();
        }
    }

    /// Accumulated seconds.
    pub fn secs(&self) -> f64 {
        self.acc + self.since.map_or(0.0, |m| self.since_mark(m))
    }

    /// The time base.
    pub fn base(&self) -> TimeBase {
        self.base
    }
}
