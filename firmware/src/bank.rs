//! The actuator outputs of both images: a bank that records the commanded forces (the QEMU
//! image prints them over semihosting after each request, outside the timed region). A
//! station binds [`ActuatorBank`] to its DACs or drive interfaces instead.

use sapo_core::controller::{ActuatorBank, ActuatorFault};
use sapo_core::M_MAX;

/// Records the last commanded force of every actuator.
#[derive(Debug)]
pub struct RecordingBank {
    /// Actuators that exist.
    pub m: usize,
    /// Last commanded force per actuator (lbf).
    pub forces: [f32; M_MAX],
    /// Commands since the last [`RecordingBank::take_commands`].
    pub commands: u32,
    /// `zero_all` calls since the last [`RecordingBank::take_commands`].
    pub zeroed: u32,
}

impl RecordingBank {
    /// A bank of `m` actuators at zero force.
    pub const fn new(m: usize) -> Self {
        RecordingBank {
            m,
            forces: [0.0; M_MAX],
            commands: 0,
            zeroed: 0,
        }
    }

    /// Returns and resets the command counters.
    pub fn take_commands(&mut self) -> (u32, u32) {
        let r = (self.commands, self.zeroed);
        self.commands = 0;
        self.zeroed = 0;
        r
    }
}

impl ActuatorBank for RecordingBank {
    fn command(&mut self, j: usize, force: f32) -> Result<(), ActuatorFault> {
        match self.forces.get_mut(j) {
            Some(f) if j < self.m => {
                *f = force;
                self.commands += 1;
                Ok(())
            }
            _ => Err(ActuatorFault { actuator: j as u8 }),
        }
    }

    fn zero_all(&mut self) {
        self.forces = [0.0; M_MAX];
        self.zeroed += 1;
    }
}
