//! Arbitrary bytes as a request frame to a controller (a small greedy plant). Nothing may
//! panic, and every non-Ok reply must leave every actuator at zero force.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sapo_core::clock::NoClock;
use sapo_core::controller::{ActuatorBank, ActuatorFault, Controller, ControllerMemory};
use sapo_core::plant::Plant;
use sapo_core::wire::frame::{encode_frame, max_frame_len};
use sapo_core::wire::msg::Status;

struct Bank([f32; 4]);

impl ActuatorBank for Bank {
    fn command(&mut self, j: usize, f: f32) -> Result<(), ActuatorFault> {
        self.0[j] = f;
        Ok(())
    }
    fn zero_all(&mut self) {
        self.0 = [0.0; 4];
    }
}

fuzz_target!(|data: &[u8]| {
    let u: Vec<f32> = (0..8 * 4)
        .map(|i| 1e-3 * (((i * 7) % 11) as f32 - 5.0))
        .collect();
    let plant = Plant::new(8, 4, &u, &[-1000.0; 4], &[1000.0; 4]).expect("valid plant");
    let mut mem = Box::new(ControllerMemory::new());
    let mut c = Controller::new(plant, None, &mut mem).expect("no weights");
    let mut bank = Bank([7.0; 4]);
    // Half the time the input is the payload of a valid frame (past the CRC), else raw bytes.
    let mut frame = if data.first().is_some_and(|b| b & 1 == 1) {
        let mut f = vec![0u8; max_frame_len(data.len())];
        let n = encode_frame(&data[1..], &mut f).expect("buffer sized by max_frame_len");
        f.truncate(n);
        f
    } else {
        data.to_vec()
    };
    // A reply without a status (info): nothing was commanded. Any other (a plan; a
    // measurement, of no plan here or of one from this same input): an error zeroes every
    // actuator.
    let Some(status) = c.handle_frame(&mut frame, &mut bank, &mut NoClock).status() else {
        assert!(bank.0.iter().all(|&f| f == 7.0));
        return;
    };
    if status != Status::Ok {
        assert!(bank.0.iter().all(|&f| f == 0.0));
    } else {
        assert!(bank.0.iter().all(|f| f.is_finite() && f.abs() <= 1000.0));
    }
});
