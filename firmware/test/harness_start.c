/* Reset for mp_harness.c on the mps2-an386: .data, .bss, the FPU, newlib's semihosting
 * handles, the command line from the host (SYS_GET_CMDLINE: QEMU's -semihosting-config
 * arg=...), then the harness's main; its status goes back through exit (SYS_EXIT). A test
 * image, not the firmware: it has stdio and a heap. */
#include <stdint.h>
#include <stdlib.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern void initialise_monitor_handles(void);
int main(int argc, char **argv);
void Reset_Handler(void);
void Fault_Handler(void);

static char cmdline[512];
static char *argv_[16];

static int semihost(int op, void *arg)
{
    register int r0 __asm("r0") = op;
    register void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst = &_sdata;
    int argc = 0;
    char *p;
    struct {
        char *buf;
        int len;
    } block = {cmdline, (int)sizeof cmdline - 1};
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0;
    }
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20; /* the FPU */
    initialise_monitor_handles();
    if (semihost(0x15, &block) == 0) { /* SYS_GET_CMDLINE */
        for (p = cmdline; *p && argc < 15;) {
            while (*p == ' ') {
                *p++ = 0;
            }
            if (*p) {
                argv_[argc++] = p;
            }
            while (*p && *p != ' ') {
                p++;
            }
        }
    }
    argv_[argc] = 0;
    exit(main(argc, argv_));
}

void Fault_Handler(void)
{
    exit(70);
}

typedef void (*vector)(void);
__attribute__((section(".vectors"), used)) static const vector vectors[16] = {
    (vector)(uintptr_t)&_estack, Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler,
    Fault_Handler, Fault_Handler, 0, 0, 0, 0, Fault_Handler, Fault_Handler, 0, Fault_Handler,
    Fault_Handler,
};

/* newlib's exit runs __libc_fini_array, which calls _fini (crti.o's, not linked here). */
void _init(void);
void _fini(void);
void _init(void) {}
void _fini(void) {}
