/* Portable firmware core: serial framing, commands, telemetry. See ../PROTOCOL.md. */
#ifndef SOFTBEND_APP_H
#define SOFTBEND_APP_H
#include <stdint.h>
#include "cal.h"
#include "control.h"

typedef struct {
    uint16_t crc, syn, ovf, unk, rtv, drop;
} app_counters_t;

void app_init(uint8_t reset_flags);
void app_rx_byte(uint8_t b);     /* receive interrupt */
uint8_t app_tx_pop(uint8_t *b);  /* transmit interrupt: 1 if a byte was taken */
void app_poll(void);             /* main loop: handle received lines */
uint8_t app_rx_pending(void);    /* bytes or a vent request wait for app_poll */
void app_tick(uint16_t mon_adc, uint16_t a1_adc); /* main loop, once per millisecond */

/* for host unit tests */
const ctl_t *app_ctl(void);
const cal_t *app_cal(void);
const app_counters_t *app_counters(void);
uint8_t app_cal_from_eeprom(void);
#endif
