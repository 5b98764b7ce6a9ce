/*
 * The tick counted on the M4: the firmware's fw_rig_tick with the simulated rig, a
 * CoilCommand for the newest frame waiting in the receive buffer before each tick (the
 * loop closed as a host closes it), armed, for BENCH_TICKS ticks. Run under QEMU with
 * `-icount shift=0` (one instruction = 1 ns of virtual time); SysTick on the processor
 * clock (25 MHz here: 40 instructions a count) measures each tick. Prints, by
 * semihosting: "ticks N insns_mean M insns_max X insns_status S calib_20000 C ..." (C: a
 * loop of 20,000 instructions counted the same way) and exits.
 * Not the firmware: its own board HAL (time advanced by the bench, bytes in memory).
 */
#include "cmsdk.h"
#include "fw_hal.h"
#include "fw_rig.h"

#ifndef BENCH_TICKS
#define BENCH_TICKS 2000u
#endif
#define NS_PER_COUNT (1000000000u / SYSCLK_HZ)

static uint64_t now_us;
static uint8_t rx[64];
static uint32_t rx_n, rx_i;
static fw_rig fw;

uint64_t fw_hal_time_us(void) { return now_us; }
uint32_t fw_hal_irq_save(void) { return 0; }
void fw_hal_irq_restore(uint32_t saved) { (void)saved; }
void fw_hal_idle(void) {}

int fw_hal_rx(uint8_t *byte)
{
    if (rx_i >= rx_n) {
        return 0;
    }
    *byte = rx[rx_i++];
    return 1;
}

int fw_hal_tx(const uint8_t *data, size_t n)
{
    volatile uint8_t sink = 0;
    size_t i;
    for (i = 0; i < n; ++i) { /* the bytes written to the UART's data register */
        sink = data[i];
    }
    (void)sink;
    return 1;
}

static int semihost(int op, const void *arg)
{
    register int r0 __asm("r0") = op;
    register const void *r1 __asm("r1") = arg;
    __asm volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static char *put_u(char *p, uint32_t v)
{
    char d[12];
    int n = 0;
    do {
        d[n++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (n) {
        *p++ = d[--n];
    }
    return p;
}

static char *put_s(char *p, const char *s)
{
    while (*s) {
        *p++ = *s++;
    }
    return p;
}

static void queue(const mp_message *m, uint8_t session)
{
    mp_encode_serial(m, session, rx);
    rx_n = MP_SERIAL_WIRE_LEN;
    rx_i = 0;
}

static void control(uint8_t counter, uint8_t op, uint16_t arg)
{
    mp_message m = {0};
    m.kind = MP_CONTROL;
    m.u.control.counter = counter;
    m.u.control.opcode = op;
    m.u.control.arg = arg;
    queue(&m, 0);
    fw_rig_poll(&fw);
}

int main(void)
{
    mp_rig_config cfg = {0};
    uint64_t sum = 0, status_sum = 0;
    uint32_t k, max = 0, n_status = 0, calib;
    char out[160], *p = out;
    cfg.node_id = 1;
    cfg.watchdog_ms = 250;
    cfg.overvoltage_mv = MP_OVERVOLTAGE_NONE;
    fw_rig_init(&fw, &cfg, FW_PERIOD_US);
    fw_rig_tick(&fw); /* a reading, so that Arm is allowed */
    control(0, MP_OP_GET_VERSION, MP_PROTO_MAJOR << 8 | MP_PROTO_MINOR);
    control(1, MP_OP_ARM, 0x4242);
    SYST_RVR = 0x00FFFFFFu;
    SYST_CVR = 0;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_CLKSOURCE; /* no interrupt: a counter */
    { /* calibration: 10,000 x (subs, bne) = 20,000 instructions, counted the same way */
        uint32_t t0 = SYST_CVR, t1, n = 10000u;
        __asm volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n)::"cc");
        t1 = SYST_CVR;
        calib = ((t0 - t1) & 0x00FFFFFFu) * NS_PER_COUNT;
    }
    for (k = 0; k < BENCH_TICKS; ++k) {
        mp_message c = {0};
        uint32_t t0, t1, insns;
        int status = now_us + FW_PERIOD_US >= fw.next_status_us;
        c.kind = MP_COIL_COMMAND;
        c.u.coil_command.counter = (uint8_t)(k & 0xFu);
        c.u.coil_command.answers_seq = fw.rig.newest_seq;
        c.u.coil_command.upper_mv = (int16_t)(12 + (int32_t)(k % 50u) - 25);
        c.u.coil_command.enable = 1;
        queue(&c, fw.rig.session);
        now_us += FW_PERIOD_US;
        t0 = SYST_CVR;
        fw_rig_tick(&fw);
        t1 = SYST_CVR;
        insns = ((t0 - t1) & 0x00FFFFFFu) * NS_PER_COUNT; /* counts down */
        sum += insns;
        if (insns > max) {
            max = insns;
        }
        if (status) {
            status_sum += insns;
            n_status++;
        }
    }
    p = put_s(p, "ticks ");
    p = put_u(p, BENCH_TICKS);
    p = put_s(p, " insns_mean ");
    p = put_u(p, (uint32_t)(sum / BENCH_TICKS));
    p = put_s(p, " insns_max ");
    p = put_u(p, max);
    p = put_s(p, " insns_status ");
    p = put_u(p, n_status ? (uint32_t)(status_sum / n_status) : 0u);
    p = put_s(p, " calib_20000 ");
    p = put_u(p, calib);
    p = put_s(p, " state ");
    p = put_u(p, fw.rig.state);
    p = put_s(p, " missed ");
    p = put_u(p, fw.rig.missed_commands);
    p = put_s(p, "\n");
    *p = 0;
    semihost(0x04, out);                       /* SYS_WRITE0 */
    semihost(0x18, (const void *)0x20026u);    /* SYS_EXIT: ADP_Stopped_ApplicationExit */
    return 0;
}

void SysTick_Handler(void) {}
void UART0RX_Handler(void) {}
void UART0TX_Handler(void) {}
