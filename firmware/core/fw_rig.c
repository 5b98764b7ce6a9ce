/* The portable rig firmware's tick; see fw_rig.h. */
#include "fw_rig.h"

#include "fw_hal.h"

#define STATUS_EVERY_US 100000u
#define STATUS_PAGES 6u

void fw_rig_init(fw_rig *f, const mp_rig_config *cfg, uint32_t period_us)
{
    mp_rig_init(&f->rig, cfg);
    mp_stream_init(&f->rx);
    f->period_us = period_us;
    f->next_status_us = 0;
    f->ticks = 0;
    f->unsent = 0;
    f->out_upper = 0;
    f->out_lower = 0;
    f->sensor_valid = 0;
    f->last_state = 0xFFu; /* the first tick sends Status page 0 */
    f->last_faults = 0xFFu;
}

static uint64_t now_ns(void)
{
    return fw_hal_time_us() * 1000u;
}

static void send(fw_rig *f, const mp_message *m)
{
    uint8_t wire[MP_SERIAL_WIRE_LEN];
    if (mp_encode_serial(m, 0, wire) != MP_OK || !fw_hal_tx(wire, sizeof wire)) {
        f->unsent++;
    }
}

/* The coils follow the output the state machine drives, the moment it changes. */
static void follow_output(fw_rig *f)
{
    int16_t up, lo;
    mp_rig_output(&f->rig, &up, &lo);
    if (up != f->out_upper || lo != f->out_lower) {
        f->out_upper = up;
        f->out_lower = lo;
        fw_hal_coil_write(up, lo);
    }
}

/* Status page 0 as soon as the state or the faults change, before the next frame, so the
 * host's fault line carries the rig's fault code (docs/rig.md). */
static void state_changed(fw_rig *f)
{
    mp_message page;
    if (f->rig.state == f->last_state && f->rig.faults == f->last_faults) {
        return;
    }
    f->last_state = f->rig.state;
    f->last_faults = f->rig.faults;
    mp_rig_status_page(&f->rig, f->rx.errors, 0, &page);
    send(f, &page);
}

void fw_rig_poll(fw_rig *f)
{
    uint8_t byte;
    mp_message reply;
    mp_rig_poll(&f->rig, now_ns()); /* the watchdog trips at its instant */
    while (fw_hal_rx(&byte)) {
        if (mp_rig_stream_feed(&f->rig, &f->rx, byte, f->sensor_valid, now_ns(), &reply)) {
            send(f, &reply);
        }
    }
    follow_output(f);
    state_changed(f);
}

void fw_rig_tick(fw_rig *f)
{
    uint64_t t_us, t;
    int32_t up_nm = 0, lo_nm = 0;
    int16_t up_code, lo_code;
    int up_valid, lo_valid;
    unsigned has;
    mp_message m;
    uint8_t page;

    fw_rig_poll(f); /* the freshest valid command in force before the sample */
    t_us = fw_hal_time_us();
    t = t_us * 1000u;
    mp_rig_tick(&f->rig, t);
    follow_output(f);
    state_changed(f);
    has = fw_hal_sensor_read(&up_nm, &lo_nm);
    up_valid = mp_position_encode(up_nm, (has & FW_HAS_UPPER) != 0, &up_code);
    lo_valid = mp_position_encode(lo_nm, (has & FW_HAS_LOWER) != 0, &lo_code);
    f->sensor_valid = (uint8_t)up_valid;
    if (t_us >= f->next_status_us) {
        for (page = 0; page < STATUS_PAGES; ++page) {
            mp_rig_status_page(&f->rig, f->rx.errors, page, &m);
            send(f, &m);
        }
        f->next_status_us = t_us + STATUS_EVERY_US;
    }
    mp_rig_sensor_frame(&f->rig, t, up_code, up_valid, lo_code, lo_valid, &m);
    send(f, &m);
    f->ticks++;
}
