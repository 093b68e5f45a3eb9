//! Boot, common to both images: parse the model in flash, check that the weights are bound to
//! this surrogate, build the controller; and the refusal loop an image runs when that fails.

use crate::model;
use core::fmt;
use sapo_core::controller::{
    ActuatorBank, Controller, ControllerError, ControllerMemory, Identity, Link, REQUEST_FRAME_LEN,
};
use sapo_core::model::blob::{
    parse_qnet_bound, parse_surrogate, plant_fingerprint, weights_fingerprint, BlobError,
};
use sapo_core::plant::PlantError;
use sapo_core::wire::frame::{decode_msg, encode_msg, Feed, FrameAccumulator};
use sapo_core::wire::msg::{PlanReply, Reply, Request, Status, REPLY_MAX_SIZE};

/// Why the image has no controller.
#[derive(Clone, Copy, Debug)]
pub enum BootError {
    /// The surrogate blob does not parse.
    Surrogate(BlobError),
    /// The surrogate is not a valid plant.
    Plant(PlantError),
    /// The weight blob does not parse (an old format version included).
    Weights(BlobError),
    /// The weights do not fit the plant (shape, bounds, or bound to another surrogate).
    Controller(ControllerError),
}

impl fmt::Display for BootError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BootError::Surrogate(e) => write!(f, "surrogate blob: {e}"),
            BootError::Plant(e) => write!(f, "surrogate: {e}"),
            BootError::Weights(e) => write!(f, "weight blob: {e}"),
            BootError::Controller(e) => write!(f, "{e}"),
        }
    }
}

/// The firmware version, from the crate's.
pub fn version() -> (u16, u16, u16) {
    let p = |s: &str| s.parse().unwrap_or(0);
    (
        p(env!("CARGO_PKG_VERSION_MAJOR")),
        p(env!("CARGO_PKG_VERSION_MINOR")),
        p(env!("CARGO_PKG_VERSION_PATCH")),
    )
}

/// The controller for the model in flash, working in `mem`. Never inlined: the parse's
/// temporaries must not stay in the caller's frame (the image's `main`, under every mode).
#[inline(never)]
pub fn controller(mem: &'static mut ControllerMemory) -> Result<Controller<'static>, BootError> {
    let sv = parse_surrogate(model::surrogate()).map_err(BootError::Surrogate)?;
    let plant = sv.plant().map_err(BootError::Plant)?;
    let fp = plant_fingerprint(model::surrogate()).map_err(BootError::Surrogate)?;
    let (net, bound) = if model::weights().is_empty() {
        (None, 0)
    } else {
        let (q, b) = parse_qnet_bound(model::weights()).map_err(BootError::Weights)?;
        (Some(q), b)
    };
    let id = Identity {
        version: version(),
        plant: fp,
        weights: weights_fingerprint(model::weights()),
        weights_plant: bound,
    };
    Controller::new_bound(plant, net, mem, id).map_err(BootError::Controller)
}

/// The image without a controller: every actuator stays at zero force, and every request
/// frame is answered with [`Status::NoModel`] (its id when it decodes, else
/// [`Status::BadFrame`]). Never returns (a watchdog is fed through `link`, see
/// [`crate::watchdog::Fed`]).
pub fn refuse_forever<L: Link + ?Sized, B: ActuatorBank>(link: &mut L, bank: &mut B) -> ! {
    bank.zero_all();
    let mut rx = FrameAccumulator::<REQUEST_FRAME_LEN>::new();
    let mut enc = [0u8; REPLY_MAX_SIZE];
    let mut tx = [0u8; sapo_core::controller::REPLY_FRAME_LEN];
    let mut chunk = [0u8; 64];
    loop {
        let got = link.read(&mut chunk);
        let mut rest = &chunk[..got.min(chunk.len())];
        while !rest.is_empty() {
            let (consumed, reply) = match rx.feed(rest) {
                Feed::Pending => (rest.len(), None),
                Feed::Frame { consumed, frame } => {
                    let r = match decode_msg::<Request>(frame) {
                        Ok(req) => PlanReply::error(req.id(), Status::NoModel, 0),
                        Err(_) => PlanReply::error(0, Status::BadFrame, 0),
                    };
                    (consumed, Some(r))
                }
                Feed::Oversize { consumed } => {
                    (consumed, Some(PlanReply::error(0, Status::BadFrame, 0)))
                }
            };
            rest = &rest[consumed.min(rest.len())..];
            if let Some(r) = reply {
                bank.zero_all();
                if let Ok(n) = encode_msg(&Reply::Plan(r), &mut enc, &mut tx) {
                    let _ = link.write(&tx[..n]);
                }
            }
        }
    }
}
