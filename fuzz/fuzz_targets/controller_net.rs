//! Arbitrary bytes as a request frame to the controller of the committed firmware model
//! (`firmware/model/surrogate.bin` and `weights.bin`, the blobs the image bakes in): the int8
//! network is loaded, so plan requests run the learned policy (layer-1 fold, int8 passes, the
//! planner's checks) as well as the LP. Nothing may panic, every non-Ok reply leaves every
//! actuator at zero force, and an Ok plan never commands a force outside its bounds.
//!
//! Half the time (first byte odd) the rest of the input is the payload of a valid frame, so the
//! message decoder and the controller see it past COBS and the CRC; otherwise the input is a
//! stream of up to four frames (so a measure request can follow its plan). The seeds
//! (`fuzz/seeds/controller_net/`, written by `fuzz/make-seeds.sh`) are real plan, measure and
//! info requests for this plant.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sapo_core::clock::NoClock;
use sapo_core::controller::{ActuatorBank, ActuatorFault, Controller, ControllerMemory, Identity};
use sapo_core::model::blob::{
    parse_qnet_bound, parse_surrogate, plant_fingerprint, weights_fingerprint, AlignedBlob,
};
use sapo_core::wire::frame::{encode_frame, max_frame_len};
use sapo_core::wire::msg::Status;
use sapo_core::M_MAX;
use std::sync::OnceLock;

static SURROGATE: &[u8] = include_bytes!("../../firmware/model/surrogate.bin");
static WEIGHTS: &[u8] = include_bytes!("../../firmware/model/weights.bin");

/// 4-byte aligned copies (the surrogate view borrows `U` as `&[f32]`), kept in a static so that
/// they stay reachable (LeakSanitizer reports a leaked box whose only pointer is into its
/// contents).
fn blobs() -> (&'static [u8], &'static [u8]) {
    static B: OnceLock<(AlignedBlob, AlignedBlob)> = OnceLock::new();
    let (s, w) = B.get_or_init(|| {
        (
            AlignedBlob::from_bytes(SURROGATE),
            AlignedBlob::from_bytes(WEIGHTS),
        )
    });
    (s.as_bytes(), w.as_bytes())
}

struct Bank {
    f: [f32; M_MAX],
    lo: [f32; M_MAX],
    hi: [f32; M_MAX],
}

impl ActuatorBank for Bank {
    fn command(&mut self, j: usize, f: f32) -> Result<(), ActuatorFault> {
        assert!(
            f >= self.lo[j] && f <= self.hi[j],
            "actuator {j} commanded {f} outside [{}, {}]",
            self.lo[j],
            self.hi[j]
        );
        self.f[j] = f;
        Ok(())
    }
    fn zero_all(&mut self) {
        self.f = [0.0; M_MAX];
    }
}

fuzz_target!(|data: &[u8]| {
    let (sur, wts) = blobs();
    let sv = parse_surrogate(sur).expect("the committed surrogate blob parses");
    let plant = sv.plant().expect("and is a valid plant");
    let (net, bound) = parse_qnet_bound(wts).expect("the committed weight blob parses");
    let id = Identity {
        version: (0, 0, 0),
        plant: plant_fingerprint(sur).expect("fingerprint"),
        weights: weights_fingerprint(wts),
        weights_plant: bound,
    };
    let mut bank = Bank {
        f: [7.0; M_MAX],
        lo: [0.0; M_MAX],
        hi: [0.0; M_MAX],
    };
    for j in 0..plant.m() {
        (bank.lo[j], bank.hi[j]) = plant.bounds(j);
    }
    let m = plant.m();
    let mut mem = Box::new(ControllerMemory::new());
    let mut c = Controller::new_bound(plant, Some(net), &mut mem, id)
        .expect("the committed weights are bound to the committed surrogate");
    // Odd first byte: the rest is one payload inside a valid frame. Else the input is a stream
    // of up to four frames split at their 0x00 delimiters (a plan, then its measurement, ...),
    // handled in order by the same controller.
    let frames: Vec<Vec<u8>> = if data.first().is_some_and(|b| b & 1 == 1) {
        let mut f = vec![0u8; max_frame_len(data.len())];
        let n = encode_frame(&data[1..], &mut f).expect("buffer sized by max_frame_len");
        f.truncate(n);
        vec![f]
    } else {
        data.split(|&b| b == 0)
            .filter(|c| !c.is_empty())
            .take(4)
            .map(|c| c.to_vec())
            .collect()
    };
    for mut frame in frames {
        let before = bank.f;
        // A reply without a status (info) commands nothing.
        let reply = c.handle_frame(&mut frame, &mut bank, &mut NoClock);
        let Some(status) = reply.status() else {
            assert!(
                bank.f == before,
                "an {} reply commanded forces",
                reply.name()
            );
            continue;
        };
        if status != Status::Ok {
            assert!(
                bank.f[..m].iter().all(|&f| f == 0.0),
                "{status:?} left forces applied"
            );
        } else {
            assert!(bank.f[..m].iter().all(|f| f.is_finite()));
        }
    }
});
