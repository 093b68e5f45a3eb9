/* QEMU `mps2-an386` (Arm AN386: Cortex-M4 with FPU), the default link map of the firmware.
 *
 * QEMU's hw/arm/mps2.c maps ZBT SSRAM1 (4 MiB) at 0x00000000 (code; the vector table is read
 * from address 0) and ZBT SSRAM 2&3 (4 MiB) at 0x20000000 (data). Both are RAM in QEMU.
 * The lengths here are capped at those of the STM32F407 (memory-stm32f407.x) so that an image
 * that links for QEMU also fits the chip: the QEMU runs measure the real budget.
 */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
