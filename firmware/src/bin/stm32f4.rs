//! The controller image for an STM32F405/407 (Cortex-M4F, 1 MiB flash at 0x08000000, 128 KiB
//! SRAM), runnable in QEMU's `netduinoplus2` (an STM32F405). See `firmware/README.md`.
//!
//! No semihosting (a board without a debugger would halt on the first `BKPT`): it reads the
//! reset cause, sets up the clocks (168 MHz from the PLL, or the 16 MHz HSI when the PLL does
//! not lock, as on QEMU, which models no RCC), USART2 (PA2 TX, PA3 RX, 115200 8N1) and the
//! IWDG, boots the model and serves requests forever, feeding the watchdog from its link
//! loop. The reset cause and the clock are kept for the controller's replies
//! (`board::status`). A model that fails its boot checks leaves every actuator at zero and
//! answers every request `NoModel`; a panic or a HardFault notes the cause and resets the
//! chip. On the host target this is an empty program.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
mod image {
    use board::bank::RecordingBank;
    use board::boot;
    use board::counter::{self, Counter};
    use board::regs::Mmio;
    use board::reset::{self, Record, ResetCause};
    use board::status::{self, BootStatus, ClockSource};
    use board::uart::{stm32, Stm32Usart, BAUD};
    use board::watchdog::{iwdg, Fed, Iwdg, Watchdog};
    use cortex_m::peripheral::SCB;
    use cortex_m_rt::{entry, exception};
    use sapo_core::controller::{ActuatorBank, Controller, ControllerMemory};

    static mut MEMORY: ControllerMemory = ControllerMemory::new();

    /// IWDG timeout on the PLL: twice the controller's 2 s plan budget.
    const WATCHDOG_MS: u32 = 4000;
    /// On the HSI every request takes 10.5 times longer (a 2 s plan 21 s): the IWDG's
    /// longest timeout that holds at the fastest LSI.
    const WATCHDOG_HSI_MS: u32 = 22_000;

    #[entry]
    fn main() -> ! {
        // The stack's overflow guard first (board::mpu); without an MPU the image still runs.
        let _ = board::mpu::enable_guard();
        // SAFETY: the RCC, flash interface, GPIOA, USART2 and IWDG register blocks of the
        // STM32F405/407 (RM0090, section 2.3); only this image drives them.
        let (mut rcc, mut flash, mut gpioa, usart2, iwdg) = unsafe {
            (
                Mmio::new(stm32::RCC_BASE),
                Mmio::new(stm32::FLASH_BASE),
                Mmio::new(stm32::GPIOA_BASE),
                Mmio::new(stm32::USART2_BASE),
                Mmio::new(iwdg::BASE),
            )
        };
        // First, before anything resets them: the RCC's flags and the reset record.
        let noted = reset::take(&mut Record);
        let cause = reset::stm32::take(&mut rcc, noted);
        // On a PLL timeout the chip runs on the HSI; the baud rate follows the clock it has.
        let (clock, core_hz, pclk, wd_ms) = match stm32::clocks_168mhz(&mut rcc, &mut flash) {
            Ok(()) => (
                ClockSource::Pll,
                stm32::SYSCLK_HZ,
                stm32::PCLK1_HZ,
                WATCHDOG_MS,
            ),
            Err(_) => (
                ClockSource::HsiFallback,
                stm32::HSI_HZ,
                stm32::HSI_HZ,
                WATCHDOG_HSI_MS,
            ),
        };
        status::record(BootStatus {
            reset: cause,
            clock,
            core_hz,
        });
        stm32::usart2_pins(&mut rcc, &mut gpioa);
        let Ok(mut uart) = Stm32Usart::new(usart2, pclk, BAUD) else {
            reset_now(ResetCause::Fault)
        };
        let mut wd = Iwdg::new(iwdg);
        // An IWDG that does not take its settings still runs (at its reset timeout, 512 ms
        // nominal): serve anyway, it resets a hung image either way.
        let _ = wd.start(wd_ms);
        let Some(cp) = cortex_m::Peripherals::take() else {
            reset_now(ResetCause::Fault)
        };
        let mut counter = Counter::start(cp.SYST);
        counter.calibrate(1000);
        // SAFETY: `main` runs once, so this is the only reference to the static ever made.
        let mem = unsafe { &mut *core::ptr::addr_of_mut!(MEMORY) };
        let mut ctrl = match boot::controller(mem) {
            Ok(c) => c,
            Err(_) => {
                let mut bank = RecordingBank::new(sapo_core::M_MAX);
                boot::refuse_forever(&mut Fed::new(&mut uart, &mut wd), &mut bank)
            }
        };
        serve(&mut ctrl, &mut uart, &mut wd, &mut counter)
    }

    /// Serves request frames on USART2 forever, feeding the watchdog from the link loop.
    /// Never inlined: the loop's buffers (a decoded request is 2 KB) stay off the stack of
    /// the boot and of the refusal path.
    #[inline(never)]
    fn serve(
        ctrl: &mut Controller<'_>,
        uart: &mut Stm32Usart<Mmio>,
        wd: &mut Iwdg<Mmio>,
        counter: &mut Counter,
    ) -> ! {
        let mut bank = RecordingBank::new(ctrl.plant().m());
        bank.zero_all();
        loop {
            let mut link = Fed::new(&mut *uart, &mut *wd);
            if ctrl
                .poll(&mut link, &mut bank, counter, |_, _, _| {})
                .is_err()
            {
                bank.zero_all();
            }
        }
    }

    /// Notes `cause` and resets the chip.
    fn reset_now(cause: ResetCause) -> ! {
        reset::note(&mut Record, cause);
        SCB::sys_reset()
    }

    #[exception]
    fn SysTick() {
        counter::on_systick();
    }

    board::hard_fault_entry!(on_hard_fault);

    /// The HardFault handler, on a fresh stack (`board::fault`): notes the fault and resets.
    extern "C" fn on_hard_fault(_sp: u32, _exc_return: u32) -> ! {
        reset_now(ResetCause::Fault)
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo) -> ! {
        reset_now(ResetCause::Fault)
    }
}

#[cfg(not(target_os = "none"))]
fn main() {}
