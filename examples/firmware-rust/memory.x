/* QEMU mps2-an386 (Cortex-M4F): code in SSRAM1 from 0, data in SSRAM2/3 from 0x20000000. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
