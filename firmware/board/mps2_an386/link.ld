/* mps2-an386 (QEMU: Cortex-M4F, code at 0x0, data at 0x20000000), sized as an STM32F407's
 * 1 MB of flash and 128 KB of SRAM so that a link that fits here fits that part. The last
 * 256 bytes of the flash are the configuration (board.c: NV_*), never linked into. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 1024K - 256
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 128K
}
ENTRY(Reset_Handler)
_stack_size = 4K;

SECTIONS
{
    .text : {
        KEEP(*(.vectors))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : {
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    .bss (NOLOAD) : {
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM
    .stack (NOLOAD) : {
        . = ALIGN(8);
        _sstack = .;
        . += _stack_size;
        _estack = .;
    } > RAM
    end = .;
}
