/*
 * The mps2-an386 HAL: time from SysTick (one interrupt per period, the sub-period from its
 * counter), the CMSDK UART0 with interrupts and a ring buffer each way, PRIMASK critical
 * sections, WFI. main: the firmware's loop (fw_rig.h) with the simulated rig (sim/) as its
 * sensor and coils. Build-time: FW_PERIOD_US (default 1000), FW_WATCHDOG_MS (default 5).
 * Boot-time, from the last words of the code memory (a real board's non-volatile
 * configuration; QEMU writes them with `-device loader`, maglev_hil/rig/qemu.py): the boot
 * epoch at NV_BOOT_EPOCH, the simulated sensor's noise seed at NV_SEED (0: unset) and the
 * simulated rig's parameters at NV_SIM (sim_params after the word SIM_NV_MAGIC; without
 * it, Table I).
 */
#include "cmsdk.h"
#include "fw_hal.h"
#include "fw_rig.h"
#include "sim_rig.h"

#ifndef FW_PERIOD_US
#define FW_PERIOD_US 1000u
#endif
#ifndef FW_WATCHDOG_MS
#define FW_WATCHDOG_MS 5u
#endif
#define CYCLES_PER_US (SYSCLK_HZ / 1000000u)
#define RELOAD (CYCLES_PER_US * FW_PERIOD_US)
#define NV_BOOT_EPOCH (*(volatile const uint32_t *)0x000FFFF0u)
#define NV_SEED (*(volatile const uint32_t *)0x000FFFF4u)
#define NV_SIM 0x000FFF00u
#define SIM_NV_MAGIC 0x504D4953u /* "SIMP" */
#define RX_SIZE 256u /* powers of two: the indices wrap by masking */
#define TX_SIZE 512u

static volatile uint32_t periods;     /* SysTick interrupts so far */
static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint32_t rx_head, rx_tail, rx_dropped;
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint32_t tx_head, tx_tail;
static volatile uint8_t tx_busy;

uint32_t fw_hal_irq_save(void)
{
    uint32_t primask;
    __asm volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    return primask;
}

void fw_hal_irq_restore(uint32_t saved)
{
    __asm volatile("msr primask, %0" ::"r"(saved) : "memory");
}

void SysTick_Handler(void)
{
    periods = periods + 1u;
}

uint64_t fw_hal_time_us(void)
{
    uint32_t s = fw_hal_irq_save(), n = periods, v = SYST_CVR;
    if (SCB_ICSR & SCB_ICSR_PENDSTSET) { /* wrapped since the interrupt was masked */
        v = SYST_CVR;
        n++;
    }
    fw_hal_irq_restore(s);
    return (uint64_t)n * FW_PERIOD_US + (RELOAD - 1u - v) / CYCLES_PER_US;
}

void UART0RX_Handler(void)
{
    UART_INTCLEAR = UART_INT_RX;
    while (UART_STATE & UART_STATE_RXFULL) {
        uint8_t b = (uint8_t)UART_DATA;
        if (rx_head - rx_tail < RX_SIZE) {
            rx_buf[rx_head % RX_SIZE] = b;
            rx_head = rx_head + 1u;
        } else {
            rx_dropped = rx_dropped + 1u;
        }
    }
}

void UART0TX_Handler(void)
{
    UART_INTCLEAR = UART_INT_TX;
    if (tx_tail != tx_head) {
        UART_DATA = tx_buf[tx_tail % TX_SIZE];
        tx_tail = tx_tail + 1u;
    } else {
        tx_busy = 0;
    }
}

int fw_hal_rx(uint8_t *byte)
{
    if (rx_tail == rx_head) {
        return 0;
    }
    *byte = rx_buf[rx_tail % RX_SIZE];
    __asm volatile("dmb" ::: "memory");
    rx_tail = rx_tail + 1u;
    return 1;
}

int fw_hal_tx(const uint8_t *data, size_t n)
{
    uint32_t s = fw_hal_irq_save();
    size_t i;
    if (TX_SIZE - (tx_head - tx_tail) < n) {
        fw_hal_irq_restore(s);
        return 0;
    }
    for (i = 0; i < n; ++i) {
        tx_buf[(tx_head + i) % TX_SIZE] = data[i];
    }
    tx_head = tx_head + (uint32_t)n;
    if (!tx_busy && tx_tail != tx_head) { /* start the chain; the TX interrupt goes on */
        tx_busy = 1;
        UART_DATA = tx_buf[tx_tail % TX_SIZE];
        tx_tail = tx_tail + 1u;
    }
    fw_hal_irq_restore(s);
    return 1;
}

static uint32_t ticks_done;

void fw_hal_idle(void)
{
    uint32_t s = fw_hal_irq_save(); /* WFI wakes on a pending interrupt even when masked */
    if (rx_tail == rx_head && periods == ticks_done) {
        __asm volatile("wfi");
    }
    fw_hal_irq_restore(s);
}

static fw_rig fw;

int main(void)
{
    mp_rig_config cfg = {0};
    cfg.node_id = 1;
    cfg.boot_epoch = (uint16_t)NV_BOOT_EPOCH;
    if (*(volatile const uint32_t *)NV_SIM == SIM_NV_MAGIC) {
        sim_rig_params((const sim_params *)(NV_SIM + 4u));
    }
    if (NV_SEED) {
        sim_rig_seed(NV_SEED);
    }
    cfg.watchdog_ms = FW_WATCHDOG_MS;
    cfg.overvoltage_mv = MP_OVERVOLTAGE_NONE;
    cfg.fw_major = 0;
    cfg.fw_minor = 1;
    cfg.fw_patch = 0;
    fw_rig_init(&fw, &cfg, FW_PERIOD_US);

    UART_BAUDDIV = SYSCLK_HZ / 921600u;
    UART_CTRL = UART_CTRL_TX_EN | UART_CTRL_RX_EN | UART_CTRL_TX_INTEN | UART_CTRL_RX_INTEN;
    NVIC_IPR(UART0_RX_IRQ) = 0x40u; /* the bytes first: RX above TX above SysTick */
    NVIC_IPR(UART0_TX_IRQ) = 0x60u;
    SCB_SHPR3 = (SCB_SHPR3 & 0x00FFFFFFu) | 0x80u << 24;
    NVIC_ISER0 = (1u << UART0_RX_IRQ) | (1u << UART0_TX_IRQ);
    SYST_RVR = RELOAD - 1u;
    SYST_CVR = 0;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE;

    for (;;) {
        uint32_t due = periods;
        fw_rig_poll(&fw);
        if (due != ticks_done) { /* late by more than a period: the missed ones skipped */
            ticks_done = due;
            fw_rig_tick(&fw);
        }
        fw_hal_idle();
    }
}
