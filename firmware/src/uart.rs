//! The controller's serial link: two UART drivers behind the core's
//! [`sapo_core::controller::Link`] trait, and the STM32F407 clock and pin set-up they need.
//!
//! - [`CmsdkUart`]: the Arm CMSDK APB UART, UART0 of QEMU's `mps2-an386` at
//!   [`cmsdk::UART0_BASE`] (25 MHz APB clock), which QEMU connects to a host pty, unix socket
//!   or TCP port with `-serial`.
//! - [`Stm32Usart`]: the STM32F4 USART (RM0090, section 30), USART2 on PA2 (TX) / PA3 (RX),
//!   alternate function 7, 115200 baud 8N1, with the core at 168 MHz from the HSI through the
//!   PLL ([`stm32::clocks_168mhz`], APB1 at 42 MHz) — see `firmware/README.md`.
//!
//! Everything here is written against [`Regs`] (32-bit register reads and writes at byte
//! offsets from a peripheral base), so the register logic (baud divisors, the enable
//! sequence, the status-flag handling, the PLL sequence) is unit-tested on the host with a
//! simulated register file; on the target [`Mmio`] does volatile accesses.
//!
//! The link is half duplex request/response: the host sends one frame and waits for its
//! reply. Both UARTs hold one received byte (no FIFO), so bytes that arrive while an episode
//! runs are lost on the STM32 (counted as overruns, and the frame then fails its CRC and is
//! answered `BadFrame`) and held back by QEMU (which only delivers a byte when the data
//! register is empty).
//!
//! Every wait on a status flag is bounded ([`SPIN_LIMIT`] polls): a stuck peripheral gives
//! [`UartError::Timeout`] (or a [`LinkError`]), never a hang.

pub use crate::regs::{Mmio, Regs};
use sapo_core::controller::{Link, LinkError};

/// Largest number of status polls a wait makes before it gives up.
pub const SPIN_LIMIT: u32 = 1 << 24;

/// The baud rate of the controller link on both boards.
pub const BAUD: u32 = 115_200;

/// Why a UART could not be set up or used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum UartError {
    /// The clock cannot produce the baud rate (divisor out of range: clock Hz, baud).
    BaudRate(u32, u32),
    /// A status flag did not come up within [`SPIN_LIMIT`] polls (`what`).
    Timeout(&'static str),
}

impl core::fmt::Display for UartError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            UartError::BaudRate(c, b) => write!(f, "uart: {b} baud not reachable from {c} Hz"),
            UartError::Timeout(w) => write!(f, "uart: timed out waiting for {w}"),
        }
    }
}

/// Polls `cond` until it holds, at most [`SPIN_LIMIT`] times.
fn wait(cond: impl FnMut() -> bool, what: &'static str) -> Result<(), UartError> {
    wait_limit(cond, SPIN_LIMIT, what)
}

/// Polls `cond` until it holds, at most `limit` times.
fn wait_limit(cond: impl FnMut() -> bool, limit: u32, what: &'static str) -> Result<(), UartError> {
    if crate::regs::wait_for(cond, limit) {
        Ok(())
    } else {
        Err(UartError::Timeout(what))
    }
}

/// Registers and bits of the CMSDK APB UART (Arm DDI 0479, "APB UART").
pub mod cmsdk {
    /// UART0 of `mps2-an386` (QEMU's first `-serial`).
    pub const UART0_BASE: usize = 0x4000_4000;
    /// The APB clock of `mps2-an386`.
    pub const CLOCK_HZ: u32 = 25_000_000;
    /// Data register (one byte each way).
    pub const DATA: usize = 0x00;
    /// Status: TX full, RX full, TX overrun, RX overrun (write 1 to clear the overruns).
    pub const STATE: usize = 0x04;
    /// Control: TX enable, RX enable (interrupt enables left at 0: the driver polls).
    pub const CTRL: usize = 0x08;
    /// Baud divisor (clock / baud, at least 16).
    pub const BAUDDIV: usize = 0x10;
    /// `STATE`: a byte waits to be sent.
    pub const TX_FULL: u32 = 1 << 0;
    /// `STATE`: a received byte waits in `DATA`.
    pub const RX_FULL: u32 = 1 << 1;
    /// `STATE`: a byte arrived while `DATA` was full and was lost.
    pub const RX_OVERRUN: u32 = 1 << 3;
    /// `CTRL`: transmitter enable.
    pub const TX_EN: u32 = 1 << 0;
    /// `CTRL`: receiver enable.
    pub const RX_EN: u32 = 1 << 1;
}

/// The CMSDK APB UART, polled.
#[derive(Debug)]
pub struct CmsdkUart<R> {
    regs: R,
    /// Received bytes lost to overruns so far.
    pub overruns: u32,
}

impl<R: Regs> CmsdkUart<R> {
    /// Sets the divisor for `baud` from `clock_hz` and enables TX and RX (no interrupts).
    pub fn new(mut regs: R, clock_hz: u32, baud: u32) -> Result<Self, UartError> {
        let div = clock_hz.checked_div(baud).unwrap_or(0);
        if !(16..=0x000F_FFFF).contains(&div) {
            return Err(UartError::BaudRate(clock_hz, baud));
        }
        regs.write(cmsdk::CTRL, 0);
        regs.write(cmsdk::BAUDDIV, div);
        regs.write(cmsdk::STATE, cmsdk::RX_OVERRUN);
        regs.write(cmsdk::CTRL, cmsdk::TX_EN | cmsdk::RX_EN);
        Ok(CmsdkUart { regs, overruns: 0 })
    }

    /// A received byte, if one is waiting (clears and counts an overrun).
    pub fn read_byte(&mut self) -> Option<u8> {
        let st = self.regs.read(cmsdk::STATE);
        if st & cmsdk::RX_OVERRUN != 0 {
            self.regs.write(cmsdk::STATE, cmsdk::RX_OVERRUN);
            self.overruns += 1;
        }
        (st & cmsdk::RX_FULL != 0).then(|| self.regs.read(cmsdk::DATA) as u8)
    }

    /// Sends one byte once the transmitter has room.
    pub fn write_byte(&mut self, b: u8) -> Result<(), UartError> {
        let regs = &mut self.regs;
        wait(|| regs.read(cmsdk::STATE) & cmsdk::TX_FULL == 0, "TX room")?;
        self.regs.write(cmsdk::DATA, b as u32);
        Ok(())
    }
}

impl<R: Regs> Link for CmsdkUart<R> {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        read_available(buf, || self.read_byte())
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        for &b in bytes {
            self.write_byte(b).map_err(|_| LinkError)?;
        }
        Ok(())
    }
}

/// Fills `buf` while `next` has bytes; returns how many.
fn read_available(buf: &mut [u8], mut next: impl FnMut() -> Option<u8>) -> usize {
    let mut n = 0;
    while n < buf.len() {
        match next() {
            Some(b) => {
                buf[n] = b;
                n += 1;
            }
            None => break,
        }
    }
    n
}

/// Registers and bits of the STM32F4 USART, RCC, GPIO and flash interface (RM0090).
pub mod stm32 {
    use super::{wait_limit, Regs, UartError};

    /// USART2 (APB1).
    pub const USART2_BASE: usize = 0x4000_4400;
    /// Reset and clock control.
    pub const RCC_BASE: usize = 0x4002_3800;
    /// GPIO port A.
    pub const GPIOA_BASE: usize = 0x4002_0000;
    /// Flash interface (wait states).
    pub const FLASH_BASE: usize = 0x4002_3C00;
    /// The internal RC oscillator the chip starts on.
    pub const HSI_HZ: u32 = 16_000_000;
    /// Core clock after [`clocks_168mhz`].
    pub const SYSCLK_HZ: u32 = 168_000_000;
    /// APB1 clock (USART2's) after [`clocks_168mhz`].
    pub const PCLK1_HZ: u32 = 42_000_000;

    /// USART status register.
    pub const SR: usize = 0x00;
    /// USART data register.
    pub const DR: usize = 0x04;
    /// USART baud rate register.
    pub const BRR: usize = 0x08;
    /// USART control register 1.
    pub const CR1: usize = 0x0C;
    /// `SR`: overrun (cleared by reading `SR` then `DR`).
    pub const SR_ORE: u32 = 1 << 3;
    /// `SR`: a received byte waits in `DR`.
    pub const SR_RXNE: u32 = 1 << 5;
    /// `SR`: `DR` can take the next byte to send.
    pub const SR_TXE: u32 = 1 << 7;
    /// `CR1`: receiver enable.
    pub const CR1_RE: u32 = 1 << 2;
    /// `CR1`: transmitter enable.
    pub const CR1_TE: u32 = 1 << 3;
    /// `CR1`: USART enable.
    pub const CR1_UE: u32 = 1 << 13;

    /// RCC clock control register.
    pub const RCC_CR: usize = 0x00;
    /// RCC PLL configuration register.
    pub const RCC_PLLCFGR: usize = 0x04;
    /// RCC clock configuration register.
    pub const RCC_CFGR: usize = 0x08;
    /// RCC AHB1 peripheral clock enables.
    pub const RCC_AHB1ENR: usize = 0x30;
    /// RCC APB1 peripheral clock enables.
    pub const RCC_APB1ENR: usize = 0x40;
    /// `RCC_CR`: PLL on.
    pub const CR_PLLON: u32 = 1 << 24;
    /// `RCC_CR`: PLL locked.
    pub const CR_PLLRDY: u32 = 1 << 25;
    /// `RCC_AHB1ENR`: GPIOA clock.
    pub const AHB1ENR_GPIOAEN: u32 = 1 << 0;
    /// `RCC_APB1ENR`: USART2 clock.
    pub const APB1ENR_USART2EN: u32 = 1 << 17;
    /// `FLASH_ACR`: access control (latency, prefetch, caches).
    pub const FLASH_ACR: usize = 0x00;

    /// GPIO mode register.
    pub const GPIO_MODER: usize = 0x00;
    /// GPIO pull-up/pull-down register.
    pub const GPIO_PUPDR: usize = 0x0C;
    /// GPIO alternate function register, pins 0-7.
    pub const GPIO_AFRL: usize = 0x20;

    /// `PLLCFGR` for 168 MHz from the HSI: M = 16 (1 MHz input), N = 336, P = 2, Q = 7
    /// (48 MHz for USB), source HSI.
    pub const PLLCFGR_168MHZ: u32 = 16 | (336 << 6) | (7 << 24);
    /// `CFGR` prescalers: AHB /1, APB1 /4 (42 MHz), APB2 /2 (84 MHz).
    pub const CFGR_PRESCALERS: u32 = (0b101 << 10) | (0b100 << 13);
    /// `FLASH_ACR` for 168 MHz at 2.7-3.6 V: 5 wait states, prefetch, I- and D-cache.
    pub const ACR_168MHZ: u32 = 5 | (1 << 8) | (1 << 9) | (1 << 10);

    /// Most polls of the PLL's lock and of the clock switch. The PLL locks within 200 us
    /// (STM32F405/407 datasheet, `t_LOCK`); a poll takes at least 4 cycles of the 16 MHz HSI,
    /// so this waits at least 16 ms, 80 times that, and then gives up (QEMU's `netduinoplus2`
    /// does not model the RCC: `PLLRDY` never comes).
    pub const PLL_SPIN_LIMIT: u32 = 1 << 16;
    /// `FLASH_ACR` on the HSI: 0 wait states (enough up to 30 MHz at 2.7-3.6 V), prefetch, I-
    /// and D-cache.
    pub const ACR_HSI: u32 = (1 << 8) | (1 << 9) | (1 << 10);

    /// Switches the core from the 16 MHz HSI to 168 MHz through the PLL (flash wait states
    /// first, then the prescalers, the PLL, the switch). When the PLL does not lock or the
    /// switch does not take within [`PLL_SPIN_LIMIT`] polls, everything is undone (system
    /// clock back on the HSI, prescalers /1, PLL off, flash at 0 wait states), so the chip
    /// runs on the HSI with APB1 at [`HSI_HZ`] (the caller then sets the baud rate from it),
    /// and the error says which wait failed.
    pub fn clocks_168mhz(rcc: &mut impl Regs, flash: &mut impl Regs) -> Result<(), UartError> {
        flash.write(FLASH_ACR, ACR_168MHZ);
        rcc.modify(
            RCC_CFGR,
            (0b111 << 10) | (0b111 << 13) | (0b1111 << 4),
            CFGR_PRESCALERS,
        );
        rcc.write(RCC_PLLCFGR, PLLCFGR_168MHZ);
        rcc.modify(RCC_CR, 0, CR_PLLON);
        let r = wait_limit(
            || rcc.read(RCC_CR) & CR_PLLRDY != 0,
            PLL_SPIN_LIMIT,
            "PLL lock",
        )
        .and_then(|()| {
            rcc.modify(RCC_CFGR, 0b11, 0b10);
            wait_limit(
                || (rcc.read(RCC_CFGR) >> 2) & 0b11 == 0b10,
                PLL_SPIN_LIMIT,
                "PLL as system clock",
            )
        });
        if r.is_err() {
            rcc.modify(
                RCC_CFGR,
                0b11 | (0b111 << 10) | (0b111 << 13) | (0b1111 << 4),
                0,
            );
            rcc.modify(RCC_CR, CR_PLLON, 0);
            flash.write(FLASH_ACR, ACR_HSI);
        }
        r
    }

    /// Clocks GPIOA and USART2 and puts PA2 (TX) and PA3 (RX, pulled up) on alternate
    /// function 7.
    pub fn usart2_pins(rcc: &mut impl Regs, gpioa: &mut impl Regs) {
        rcc.modify(RCC_AHB1ENR, 0, AHB1ENR_GPIOAEN);
        rcc.modify(RCC_APB1ENR, 0, APB1ENR_USART2EN);
        // Dummy read: the clock takes two cycles to reach the peripheral (RM0090 errata).
        let _ = rcc.read(RCC_APB1ENR);
        gpioa.modify(GPIO_AFRL, (0xF << 8) | (0xF << 12), (7 << 8) | (7 << 12));
        gpioa.modify(GPIO_PUPDR, 0b1111 << 4, 0b01 << 6);
        gpioa.modify(GPIO_MODER, 0b1111 << 4, (0b10 << 4) | (0b10 << 6));
    }

    /// `BRR` for `baud` from `pclk_hz` with 16x oversampling: `USARTDIV * 16 = pclk / baud`
    /// rounded to the nearest 16th (mantissa in bits 15:4, fraction in 3:0).
    pub fn brr(pclk_hz: u32, baud: u32) -> Result<u32, UartError> {
        if baud == 0 {
            return Err(UartError::BaudRate(pclk_hz, baud));
        }
        let v = (pclk_hz + baud / 2) / baud;
        if !(16..=0xFFFF).contains(&v) {
            return Err(UartError::BaudRate(pclk_hz, baud));
        }
        Ok(v)
    }
}

/// The STM32F4 USART, polled, 8N1.
#[derive(Debug)]
pub struct Stm32Usart<R> {
    regs: R,
    /// Received bytes lost to overruns so far.
    pub overruns: u32,
}

impl<R: Regs> Stm32Usart<R> {
    /// Sets the baud rate from the peripheral clock and enables the USART, TX and RX (8 data
    /// bits, no parity, one stop bit: the reset values of CR1/CR2).
    pub fn new(mut regs: R, pclk_hz: u32, baud: u32) -> Result<Self, UartError> {
        let brr = stm32::brr(pclk_hz, baud)?;
        regs.write(stm32::CR1, 0);
        regs.write(stm32::BRR, brr);
        regs.write(stm32::CR1, stm32::CR1_UE | stm32::CR1_TE | stm32::CR1_RE);
        Ok(Stm32Usart { regs, overruns: 0 })
    }

    /// A received byte, if one is waiting. An overrun (a byte lost) is counted; reading `DR`
    /// after `SR` clears it.
    pub fn read_byte(&mut self) -> Option<u8> {
        let sr = self.regs.read(stm32::SR);
        if sr & stm32::SR_ORE != 0 {
            self.overruns += 1;
        }
        if sr & (stm32::SR_RXNE | stm32::SR_ORE) != 0 {
            let b = self.regs.read(stm32::DR) as u8;
            if sr & stm32::SR_RXNE != 0 {
                return Some(b);
            }
        }
        None
    }

    /// Sends one byte once `DR` is empty.
    pub fn write_byte(&mut self, b: u8) -> Result<(), UartError> {
        let regs = &mut self.regs;
        wait(|| regs.read(stm32::SR) & stm32::SR_TXE != 0, "TXE")?;
        self.regs.write(stm32::DR, b as u32);
        Ok(())
    }
}

impl<R: Regs> Link for Stm32Usart<R> {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        read_available(buf, || self.read_byte())
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        for &b in bytes {
            self.write_byte(b).map_err(|_| LinkError)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    // `drop(u)` marks where a driver's borrow of the simulated registers ends.
    #![allow(clippy::unwrap_used, clippy::drop_non_drop)]
    use super::*;
    use crate::regs::sim::{Access, Mem, Sim};
    use std::collections::VecDeque;
    use std::vec::Vec;

    #[test]
    fn cmsdk_setup_divides_the_clock_and_enables_both_directions() {
        let mut sim = Sim::new(|_, _| {});
        let u = CmsdkUart::new(&mut sim, cmsdk::CLOCK_HZ, BAUD).unwrap();
        drop(u);
        assert_eq!(
            sim.writes,
            vec![
                (cmsdk::CTRL, 0),
                (cmsdk::BAUDDIV, 217), // 25 MHz / 115200 = 217.01
                (cmsdk::STATE, cmsdk::RX_OVERRUN),
                (cmsdk::CTRL, 0b11),
            ]
        );
        let mut sim = Sim::new(|_, _| {});
        assert_eq!(
            CmsdkUart::new(&mut sim, 1_000_000, BAUD).err(),
            Some(UartError::BaudRate(1_000_000, BAUD))
        );
        assert!(CmsdkUart::new(&mut sim, cmsdk::CLOCK_HZ, 0).is_err());
        assert!(sim.writes.is_empty(), "a refused divisor touches nothing");
    }

    /// A CMSDK UART whose line delivers `rx` one byte at a time (RX full until DATA is read)
    /// and whose transmitter is busy for `busy` status reads after every byte.
    fn cmsdk_line(
        rx: &[u8],
        busy: u32,
        sent: std::rc::Rc<std::cell::RefCell<Vec<u8>>>,
    ) -> impl FnMut(&mut Mem, Access) {
        let mut rx: VecDeque<u8> = rx.iter().copied().collect();
        let mut left = 0u32;
        move |m, a| {
            let (data, state) = (cmsdk::DATA / 4, cmsdk::STATE / 4);
            match a {
                Access::Write(o, v) if o == cmsdk::DATA => {
                    sent.borrow_mut().push(v as u8);
                    left = busy;
                }
                Access::Read(o) if o == cmsdk::DATA => m[state] &= !cmsdk::RX_FULL,
                Access::Read(o) if o == cmsdk::STATE => left = left.saturating_sub(1),
                _ => {}
            }
            if m[state] & cmsdk::RX_FULL == 0 {
                if let Some(b) = rx.pop_front() {
                    m[data] = b as u32;
                    m[state] |= cmsdk::RX_FULL;
                }
            }
            m[state] = (m[state] & !cmsdk::TX_FULL) | if left > 0 { cmsdk::TX_FULL } else { 0 };
        }
    }

    #[test]
    fn cmsdk_reads_what_arrives_and_waits_for_tx_room() {
        let sent = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
        let mut sim = Sim::new(cmsdk_line(b"\x05abc\x00", 3, sent.clone())).w1c(cmsdk::STATE);
        let mut u = CmsdkUart::new(&mut sim, cmsdk::CLOCK_HZ, BAUD).unwrap();
        let mut buf = [0u8; 3];
        assert_eq!(u.read(&mut buf), 3);
        assert_eq!(&buf, b"\x05ab");
        let mut rest = [0u8; 8];
        assert_eq!(u.read(&mut rest), 2);
        assert_eq!(&rest[..2], b"c\x00");
        assert_eq!(u.read(&mut rest), 0, "nothing more on the line");
        u.write(b"\x02\x01\x00").unwrap();
        assert_eq!(sent.borrow().as_slice(), b"\x02\x01\x00");
        assert_eq!(u.overruns, 0);
    }

    #[test]
    fn cmsdk_overrun_is_counted_and_cleared() {
        let mut sim = Sim::new(|_, _| {}).w1c(cmsdk::STATE);
        sim.mem[cmsdk::STATE / 4] = cmsdk::RX_OVERRUN | cmsdk::RX_FULL;
        sim.mem[cmsdk::DATA / 4] = 0x42;
        // `new` clears a stale overrun; set it again as if a byte was lost afterwards.
        let mut u = CmsdkUart::new(&mut sim, cmsdk::CLOCK_HZ, BAUD).unwrap();
        assert_eq!(u.read_byte(), Some(0x42));
        drop(u);
        sim.mem[cmsdk::STATE / 4] |= cmsdk::RX_OVERRUN;
        let mut u = CmsdkUart {
            regs: &mut sim,
            overruns: 0,
        };
        let _ = u.read_byte();
        assert_eq!(u.overruns, 1);
        drop(u);
        assert_eq!(sim.mem[cmsdk::STATE / 4] & cmsdk::RX_OVERRUN, 0);
    }

    #[test]
    fn a_transmitter_that_never_drains_is_a_link_error_not_a_hang() {
        let mut sim = Sim::new(|m: &mut Mem, _| m[cmsdk::STATE / 4] |= cmsdk::TX_FULL);
        let mut u = CmsdkUart::new(&mut sim, cmsdk::CLOCK_HZ, BAUD).unwrap();
        assert_eq!(u.write_byte(1), Err(UartError::Timeout("TX room")));
        assert_eq!(u.write(&[1]), Err(LinkError));
    }

    #[test]
    fn stm32_brr_from_the_clock_tree() {
        // 42 MHz / 115200 = 364.58 -> 365 (mantissa 22, fraction 13): 115068 baud, -0.11 %.
        assert_eq!(stm32::brr(stm32::PCLK1_HZ, BAUD), Ok(365));
        assert_eq!(365 >> 4, 22);
        assert_eq!(365 & 0xF, 13);
        // On the 16 MHz HSI: 138.9 -> 139 (0x8B).
        assert_eq!(stm32::brr(stm32::HSI_HZ, BAUD), Ok(0x8B));
        assert!(stm32::brr(stm32::PCLK1_HZ, 0).is_err());
        assert!(stm32::brr(1_000_000, BAUD).is_err(), "divisor below 16");
        assert!(
            stm32::brr(stm32::PCLK1_HZ, 300).is_err(),
            "divisor above 16 bits"
        );
    }

    #[test]
    fn stm32_usart_setup_then_bytes_both_ways() {
        let sent = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
        let tx = sent.clone();
        let mut rx: VecDeque<u8> = b"hi".iter().copied().collect();
        let mut sim = Sim::new(move |m: &mut Mem, a| {
            let (sr, dr) = (stm32::SR / 4, stm32::DR / 4);
            match a {
                Access::Write(o, v) if o == stm32::DR => {
                    tx.borrow_mut().push(v as u8);
                    m[sr] &= !stm32::SR_TXE; // busy until the next status read
                    return;
                }
                Access::Read(o) if o == stm32::DR => m[sr] &= !(stm32::SR_RXNE | stm32::SR_ORE),
                _ => {}
            }
            m[sr] |= stm32::SR_TXE;
            if m[sr] & stm32::SR_RXNE == 0 {
                if let Some(b) = rx.pop_front() {
                    m[dr] = b as u32;
                    m[sr] |= stm32::SR_RXNE;
                }
            }
        });
        let mut u = Stm32Usart::new(&mut sim, stm32::PCLK1_HZ, BAUD).unwrap();
        let mut buf = [0u8; 4];
        assert_eq!(u.read(&mut buf), 2);
        assert_eq!(&buf[..2], b"hi");
        u.write(b"ok").unwrap();
        drop(u);
        assert_eq!(sent.borrow().as_slice(), b"ok");
        assert_eq!(
            &sim.writes[..3],
            &[
                (stm32::CR1, 0),
                (stm32::BRR, 365),
                (stm32::CR1, (1 << 13) | (1 << 3) | (1 << 2)),
            ]
        );
    }

    #[test]
    fn stm32_overrun_is_counted_and_cleared_by_the_data_read() {
        let mut sim = Sim::new(|m: &mut Mem, a| {
            if a == Access::Read(stm32::DR) {
                m[0] &= !(stm32::SR_RXNE | stm32::SR_ORE);
            }
        });
        let mut u = Stm32Usart::new(&mut sim, stm32::PCLK1_HZ, BAUD).unwrap();
        drop(u);
        sim.mem[0] = stm32::SR_ORE | stm32::SR_RXNE;
        sim.mem[1] = 0x33;
        u = Stm32Usart {
            regs: &mut sim,
            overruns: 0,
        };
        assert_eq!(u.read_byte(), Some(0x33), "the byte in DR is kept");
        assert_eq!(u.overruns, 1);
        assert_eq!(u.read_byte(), None);
        drop(u);
        // Overrun without RXNE: DR is still read to clear it, nothing is returned.
        sim.mem[0] = stm32::SR_ORE;
        let mut u = Stm32Usart {
            regs: &mut sim,
            overruns: 0,
        };
        assert_eq!(u.read_byte(), None);
        assert_eq!(u.overruns, 1);
        drop(u);
        assert_eq!(sim.mem[0], 0);
    }

    #[test]
    fn stm32_pll_sequence_and_pins() {
        // RCC: PLLRDY follows PLLON, SWS follows SW.
        let mut rcc = Sim::new(|m: &mut Mem, _| {
            let cr = stm32::RCC_CR / 4;
            if m[cr] & stm32::CR_PLLON != 0 {
                m[cr] |= stm32::CR_PLLRDY;
            }
            let cfgr = stm32::RCC_CFGR / 4;
            m[cfgr] = (m[cfgr] & !0b1100) | ((m[cfgr] & 0b11) << 2);
        });
        let mut flash = Sim::new(|_, _| {});
        stm32::clocks_168mhz(&mut &mut rcc, &mut &mut flash).unwrap();
        assert_eq!(flash.writes, vec![(stm32::FLASH_ACR, 0x705)]);
        assert_eq!(rcc.mem[stm32::RCC_PLLCFGR / 4], 0x0700_5410);
        // 16 MHz / 16 * 336 / 2 = 168 MHz; APB1 = 168 / 4 = 42 MHz.
        let p = stm32::PLLCFGR_168MHZ;
        let (m, n, pdiv) = (p & 0x3F, (p >> 6) & 0x1FF, 2 * (((p >> 16) & 3) + 1));
        assert_eq!(stm32::HSI_HZ / m * n / pdiv, stm32::SYSCLK_HZ);
        assert_eq!(rcc.mem[stm32::RCC_CFGR / 4], 0x9400 | 0b1010);
        // A PLL that never locks: the chip stays on the HSI.
        let mut dead = Sim::new(|_, _| {});
        let mut flash = Sim::new(|_, _| {});
        assert_eq!(
            stm32::clocks_168mhz(&mut &mut dead, &mut &mut flash),
            Err(UartError::Timeout("PLL lock"))
        );
        assert_eq!(dead.mem[stm32::RCC_CFGR / 4] & 0b11, 0, "still on the HSI");
        // Undone: APB1 /1 again (USART2's clock is the HSI's 16 MHz, as the caller assumes),
        // the PLL off, flash back to 0 wait states; and the wait was bounded.
        assert_eq!(dead.mem[stm32::RCC_CFGR / 4], 0, "prescalers back to /1");
        assert_eq!(dead.mem[stm32::RCC_CR / 4] & stm32::CR_PLLON, 0);
        assert_eq!(
            flash.writes.last(),
            Some(&(stm32::FLASH_ACR, stm32::ACR_HSI))
        );
        let polls = dead.reads.iter().filter(|&&o| o == stm32::RCC_CR).count();
        assert_eq!(
            polls as u32,
            stm32::PLL_SPIN_LIMIT + 2,
            "PLL polls + two RMWs"
        );
        // A PLL that locks but a switch that never shows: undone too.
        let mut stuck = Sim::new(|m: &mut Mem, _| m[stm32::RCC_CR / 4] |= stm32::CR_PLLRDY);
        let mut flash = Sim::new(|_, _| {});
        assert_eq!(
            stm32::clocks_168mhz(&mut &mut stuck, &mut &mut flash),
            Err(UartError::Timeout("PLL as system clock"))
        );
        assert_eq!(stuck.mem[stm32::RCC_CFGR / 4], 0, "SW back to the HSI");

        let mut rcc = Sim::new(|_, _| {});
        let mut gpio = Sim::new(|_, _| {});
        gpio.mem[stm32::GPIO_MODER / 4] = 0xA800_0000; // PA13-15 reset state (debug pins)
        stm32::usart2_pins(&mut &mut rcc, &mut &mut gpio);
        assert_eq!(rcc.mem[stm32::RCC_AHB1ENR / 4], 1);
        assert_eq!(rcc.mem[stm32::RCC_APB1ENR / 4], 1 << 17);
        assert_eq!(gpio.mem[stm32::GPIO_MODER / 4], 0xA800_00A0);
        assert_eq!(gpio.mem[stm32::GPIO_AFRL / 4], 0x0000_7700);
        assert_eq!(gpio.mem[stm32::GPIO_PUPDR / 4], 0x40);
    }
}
