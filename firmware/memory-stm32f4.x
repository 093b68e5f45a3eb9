/* STM32F405/407 (the `stm32f4` image; QEMU's `netduinoplus2` is an STM32F405): 1 MiB flash
 * at 0x08000000 (aliased at 0, where the core reads the vector table), 128 KiB SRAM1+SRAM2
 * (contiguous) at 0x20000000 (RM0090, section 2.3 "Memory map"). The 64 KiB CCM RAM at
 * 0x10000000 is not used: DMA cannot reach it and the controller does not need it.
 *
 * Linked with flip-link (see memory-mps2-an386.x): the stack sits at the bottom of SRAM and
 * an overflow faults below 0x20000000 (reserved addresses on the chip, unmapped in QEMU).
 */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K - 8
}

/* The stack's floor (board::stack). */
_sram_start = 0x20000000;
/* The reset record (board::reset): the last 8 bytes of SRAM, outside every section. */
_reset_record = 0x20000000 + 128K - 8;
