/*
 * The portable rig firmware: the protocol codec (firmware_protocol/c/maglev_protocol.c) and
 * the rig state machine (firmware_protocol/c/mp_rig.c), driven by a fixed-period tick
 * through the HAL of fw_hal.h. No heap, no stdio, no floating point: every call here is
 * bounded in time (docs/firmware.md gives the instruction counts).
 *
 * A board's main loop:  fw_rig_init once; then forever: fw_rig_poll (received bytes into
 * the state machine, the output it drives to the coils); fw_rig_tick when the period's
 * timer has fired; fw_hal_idle.
 */
#ifndef FW_RIG_H
#define FW_RIG_H

#include "maglev_protocol.h"
#include "mp_rig.h"

typedef struct {
    mp_rig rig;
    mp_stream rx;
    uint64_t period_us;
    uint64_t next_status_us;     /* Status pages 0..5 are due */
    uint32_t ticks, unsent;      /* ticks run; frames the tx queue had no room for */
    int16_t out_upper, out_lower;/* what the coils were last told */
    uint8_t sensor_valid;        /* the upper sensor had a reading at the last tick */
    uint8_t last_state, last_faults;
} fw_rig;

void fw_rig_init(fw_rig *f, const mp_rig_config *cfg, uint32_t period_us);
/* Every received byte into the state machine, replies sent; the coils follow the output. */
void fw_rig_poll(fw_rig *f);
/* One period: the freshest valid command applied (fw_rig_poll), the state machine's tick,
 * the sensors sampled, the SensorFrame sent; Status pages every 100 ms and at once when
 * the state or the faults change. */
void fw_rig_tick(fw_rig *f);

#endif /* FW_RIG_H */
