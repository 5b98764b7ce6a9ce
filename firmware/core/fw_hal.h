/*
 * The firmware's hardware abstraction: everything the portable core (fw_rig.c) needs from a
 * board, and nothing else. A port implements these functions; the core calls them from the
 * main loop only (never from an interrupt), so a HAL's own interrupt handlers share state
 * with them through ring buffers and the critical section below.
 *
 * Three implementations: board/mps2_an386/ (QEMU's Cortex-M4 board: CMSDK UART, SysTick),
 * sim/ (the sensor and coils of a simulated rig, for any board) and test/ (POSIX, a host
 * build for the tests). docs/firmware.md is the porting guide.
 */
#ifndef FW_HAL_H
#define FW_HAL_H

#include <stddef.h>
#include <stdint.h>

/* Time since boot in microseconds, monotonic (wraps after 584,942 years). */
uint64_t fw_hal_time_us(void);

/* Critical section: mask the interrupts that touch shared state; returns what to restore. */
uint32_t fw_hal_irq_save(void);
void fw_hal_irq_restore(uint32_t saved);

/* Byte I/O: non-blocking. rx: 1 and the oldest received byte, or 0 when none waits.
 * tx: queue n bytes whole or not at all; 0 when the queue has no room (the frame is
 * dropped and counted by the core, never waited for). */
int fw_hal_rx(uint8_t *byte);
int fw_hal_tx(const uint8_t *data, size_t n);

/* The sensors: the position of the upper and lower sensor in nm (x1 = 0 at the set
 * point); the return value has bit 0 set when the upper one has a reading, bit 1 the
 * lower one. Sampled now: called once per tick. */
#define FW_HAS_UPPER 1u
#define FW_HAS_LOWER 2u
unsigned fw_hal_sensor_read(int32_t *upper_nm, int32_t *lower_nm);

/* The coils: drive these voltages (mV) from now on. Called whenever the output the state
 * machine drives changes (0 V unless ARMED), at the instant the core learns it. */
void fw_hal_coil_write(int16_t upper_mv, int16_t lower_mv);

/* Sleep until an interrupt could have changed something (WFI on a Cortex-M). */
void fw_hal_idle(void);

#endif /* FW_HAL_H */
