/* Memory layout of QEMU's `-machine mps2-an386` (ARM MPS2 with the AN386 FPGA
 * image for Cortex-M4), from QEMU's hw/arm/mps2.c (AN385 and AN386 share it):
 *   0x00000000 .. 0x003fffff  ZBT SSRAM1, 4 MiB: code; `-kernel` loads the ELF here
 *                              and the vector table at 0 gives the reset SP and PC
 *   0x20000000 .. 0x203fffff  ZBT SSRAM2&3, 4 MiB: data, bss and stack
 *   0x21000000 .. 0x21ffffff  PSRAM, 16 MiB (unused)
 * On the board SSRAM1 is RAM, not flash; here it plays the part of flash. The
 * figures reported are what a real part needs (.text + .rodata + .data of flash,
 * .data + .bss + stack of RAM), not these sizes. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
