/* STM32F407VG/ZG (feature `stm32f407`): 1 MiB flash at 0x08000000, 128 KiB SRAM1+SRAM2
 * (contiguous) at 0x20000000 (RM0090, section 2.3 "Memory map"). The 64 KiB CCM RAM at
 * 0x10000000 is not used: DMA cannot reach it and the controller does not need it.
 */
MEMORY
{
  FLASH : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
