//! The budget clocks: process CPU time from /proc and the pausable stopwatch.
#![allow(clippy::unwrap_used)]

use sapo::ppo::clock::{process_cpu_s, Stopwatch, TimeBase};
use std::time::{Duration, Instant};

/// Spins until the process has used `cpu` more seconds of CPU; returns the wall time taken.
fn burn(cpu: f64) -> f64 {
    let (c0, t0) = (process_cpu_s().unwrap(), Instant::now());
    let mut x = 1.0f64;
    while process_cpu_s().unwrap() - c0 < cpu {
        for _ in 0..10_000 {
            x = (x * 1.000_001).sin().abs() + 0.5;
        }
    }
    assert!(x.is_finite());
    t0.elapsed().as_secs_f64()
}

/// One test function: CPU time is per process and test threads run in parallel.
#[test]
fn clocks() {
    cpu_time_advances_with_work_not_with_sleep();
    stopwatches_pause_and_resume();
}

fn cpu_time_advances_with_work_not_with_sleep() {
    let c0 = process_cpu_s().expect("/proc/self/stat on Linux");
    assert!(c0 >= 0.0);
    // One thread cannot use CPU faster than real time (10 ms tick resolution).
    let wall = burn(0.2);
    assert!(wall >= 0.18, "0.2 s of CPU in {wall} s of wall time");
    let c1 = process_cpu_s().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let c2 = process_cpu_s().unwrap();
    assert!(c2 - c1 < 0.05, "sleeping used {} s of CPU", c2 - c1);
}

fn stopwatches_pause_and_resume() {
    let mut wall = Stopwatch::started(TimeBase::Wall).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    wall.pause();
    let a = wall.secs();
    assert!(a >= 0.05, "{a}");
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(wall.secs(), a, "paused");
    wall.resume();
    std::thread::sleep(Duration::from_millis(50));
    assert!(wall.secs() >= a + 0.05);

    let mut cpu = Stopwatch::started(TimeBase::Cpu).unwrap();
    assert_eq!(cpu.base(), TimeBase::Cpu);
    std::thread::sleep(Duration::from_millis(200));
    assert!(cpu.secs() < 0.05, "idle CPU stopwatch {}", cpu.secs());
    burn(0.1);
    cpu.pause();
    let b = cpu.secs();
    assert!(b >= 0.09, "{b}");
    burn(0.05);
    assert_eq!(cpu.secs(), b, "paused");
}
