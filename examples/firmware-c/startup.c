/* Minimal Cortex-M4F startup: the vector table, .data copied from flash, .bss zeroed, the FPU
 * enabled (CPACR: full access to CP10 and CP11), then main and a semihosting exit. */
#include <stdint.h>
#include <stdlib.h>

extern uint32_t _estack, _sidata, _sdata, _edata, _sbss, _ebss;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void _init(void);
void _fini(void);

/* newlib's init/fini array walkers call these; without the C runtime's crti/crtn (we bring our
 * own startup) they have nothing to do. */
void _init(void) {
}

void _fini(void) {
}

void Default_Handler(void) {
    for (;;) {
    }
}

typedef void (*vector_t)(void);

__attribute__((section(".isr_vector"), used)) static const vector_t vectors[16] = {
    (vector_t)(uintptr_t)&_estack, Reset_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, 0, 0, 0, 0, Default_Handler, Default_Handler, 0, Default_Handler, Default_Handler,
};

void Reset_Handler(void) {
    uint32_t *src = &_sidata, *dst = &_sdata;
    volatile uint32_t *const cpacr = (volatile uint32_t *)0xE000ED88u;
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; dst++) {
        *dst = 0;
    }
    *cpacr |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb");
    exit(main());
}
