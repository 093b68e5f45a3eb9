/* QEMU `mps2-an386` (Arm AN386: Cortex-M4 with FPU), the `mps2_an386` image.
 *
 * QEMU's hw/arm/mps2.c maps ZBT SSRAM1 (4 MiB) at 0x00000000 (code; the vector table is read
 * from address 0) and ZBT SSRAM 2&3 (4 MiB) at 0x20000000 (data). Both are RAM in QEMU.
 * The lengths here are capped at those of the STM32F405/407 (memory-stm32f4.x) so that an
 * image that links for QEMU also fits the chip: the QEMU runs measure the real budget.
 *
 * The image is linked with flip-link (.cargo/config.toml): it rewrites the RAM line so that
 * the statics end at its end and the stack grows down from below them to the start of SRAM
 * (an overflow then faults below 0x20000000 instead of overwriting the statics). The symbols
 * below name SRAM as it is, whatever the RAM line becomes.
 */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K - 8
}

/* The stack's floor (board::stack). */
_sram_start = 0x20000000;
/* The reset record (board::reset): the last 8 bytes of SRAM, outside every section, so that
   neither the runtime nor QEMU's reload of the ELF on a system reset clears them. */
_reset_record = 0x20000000 + 128K - 8;
