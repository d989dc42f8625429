#include "app.h"

#include <string.h>

#include "config.h"
#include "crc16.h"
#include "hal.h"

#ifdef __AVR__
#include <avr/pgmspace.h>
#else
#define PSTR(s) (s)
#define PGM_P const char *
#define pgm_read_byte(p) (*(const uint8_t *)(p))
#endif

#ifndef BUILD_ID
#define BUILD_ID "00000000"
#endif

#define MARK_OVF 0x01 /* put into the RX stream where bytes were lost */

static volatile uint8_t rx_buf[RX_RING];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t rtv_flag;
static volatile uint8_t tx_buf[TX_RING];
static volatile uint8_t tx_head, tx_tail; /* TX_RING is 256: indices wrap by themselves */

static char line[LINE_MAX + 1];
static uint8_t line_len, line_err;

static ctl_t ctl;
static cal_t cal;
static uint8_t cal_src_eeprom;
static uint8_t reset_cause;
static app_counters_t cnt;
static uint16_t stream_hz, tel_acc, tel_seq;
static uint16_t last_mon, last_a1;
static int32_t last_mon_dk;
static uint16_t tcrc;

/* ---- receive side (interrupt) ---- */

void app_rx_byte(uint8_t b)
{
    if (b == RT_VENT_BYTE) {
        hal_pwm_write(0);
        rtv_flag = 1;
    }
    if (b == MARK_OVF)
        b = 0x02; /* a received 0x01 is a syntax error, not an overrun */
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_RING - 1));
    if (next == rx_tail) {
        rx_buf[(rx_head - 1) & (RX_RING - 1)] = MARK_OVF;
        return;
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

uint8_t app_tx_pop(uint8_t *b)
{
    if (tx_tail == tx_head)
        return 0;
    *b = tx_buf[tx_tail];
    tx_tail++;
    return 1;
}

/* ---- transmit side ---- */

static uint8_t tx_free(void)
{
    return (uint8_t)(tx_tail - tx_head - 1);
}

static void tx_byte(uint8_t b)
{
    while ((uint8_t)(tx_head + 1) == tx_tail)
        hal_tx_wait();
    tx_buf[tx_head] = b;
    tx_head++;
    hal_tx_kick();
}

static void out_c(char ch)
{
    tcrc = crc16_update(tcrc, (uint8_t)ch);
    tx_byte((uint8_t)ch);
}

static void out_p(PGM_P s)
{
    char ch;
    while ((ch = (char)pgm_read_byte(s++)) != 0)
        out_c(ch);
}

static void out_u32(uint32_t v)
{
    char buf[10];
    uint8_t n = 0;
    do {
        buf[n++] = (char)('0' + v % 10);
        v /= 10;
    } while (v);
    while (n)
        out_c(buf[--n]);
}

static void out_dk(int32_t dk)
{
    if (dk < 0) {
        out_c('-');
        dk = -dk;
    }
    out_u32((uint32_t)dk / 10);
    out_c('.');
    out_c((char)('0' + dk % 10));
}

static void out_hex(uint32_t v, uint8_t digits)
{
    while (digits--) {
        uint8_t d = (uint8_t)((v >> (4 * digits)) & 0xF);
        out_c((char)(d < 10 ? '0' + d : 'A' + d - 10));
    }
}

static void out_kv(PGM_P key, uint32_t v)
{
    out_c(' ');
    out_p(key);
    out_c('=');
    out_u32(v);
}

static void out_kdk(PGM_P key, int32_t dk)
{
    out_c(' ');
    out_p(key);
    out_c('=');
    out_dk(dk);
}

static void frame_begin(char kind)
{
    tcrc = CRC16_INIT;
    out_c(kind);
}

static void frame_end(void)
{
    uint16_t c = tcrc;
    tx_byte('*');
    for (int8_t i = 3; i >= 0; i--) {
        uint8_t d = (uint8_t)((c >> (4 * i)) & 0xF);
        tx_byte((uint8_t)(d < 10 ? '0' + d : 'A' + d - 10));
    }
    tx_byte('\n');
}

static int32_t reply_seq; /* -1: unknown */

static void reply_begin(void)
{
    frame_begin('R');
    out_c(' ');
    if (reply_seq < 0)
        out_c('-');
    else
        out_u32((uint32_t)reply_seq);
}

static void reply_ok(void)
{
    reply_begin();
    out_p(PSTR(" OK"));
}

static void reply_err(uint8_t code)
{
    reply_begin();
    out_p(PSTR(" ERR "));
    out_u32(code);
    out_c(' ');
    switch (code) {
    case 1: out_p(PSTR("crc")); break;
    case 2: out_p(PSTR("syntax")); break;
    case 3: out_p(PSTR("overflow")); break;
    case 4: out_p(PSTR("unknown")); break;
    case 5: out_p(PSTR("arg")); break;
    case 6: out_p(PSTR("state")); break;
    case 7: out_p(PSTR("limit")); break;
    default: out_p(PSTR("eeprom")); break;
    }
    frame_end();
}

static void out_reset(void)
{
    out_p(PSTR(" reset="));
    if (!reset_cause) {
        out_p(PSTR("NONE"));
        return;
    }
    uint8_t first = 1;
    if (reset_cause & RST_POR) { out_p(PSTR("POR")); first = 0; }
    if (reset_cause & RST_EXT) { if (!first) out_c('+'); out_p(PSTR("EXT")); first = 0; }
    if (reset_cause & RST_BOR) { if (!first) out_c('+'); out_p(PSTR("BOR")); first = 0; }
    if (reset_cause & RST_WDT) { if (!first) out_c('+'); out_p(PSTR("WDT")); }
}

static void out_cal_src(void)
{
    out_p(cal_src_eeprom ? PSTR(" cal=eeprom") : PSTR(" cal=default"));
}

static void out_state(void)
{
    out_p(PSTR(" state="));
    out_c(ctl_state_letter(&ctl));
}

/* ---- parsing ---- */

static uint8_t parse_u32(const char *s, uint32_t max, uint32_t *out)
{
    uint32_t v = 0;
    uint8_t n = 0;
    if (!*s)
        return 0;
    for (; *s; s++, n++) {
        if (*s < '0' || *s > '9' || n >= 9)
            return 0;
        v = v * 10 + (uint32_t)(*s - '0');
    }
    if (v > max)
        return 0;
    *out = v;
    return 1;
}

/* kPa with at most one decimal -> tenths of kPa; |value| <= 9999.9 */
static uint8_t parse_dk(const char *s, int32_t *out)
{
    int8_t sign = 1;
    int32_t v = 0;
    uint8_t ndig = 0, frac = 0, seen_dot = 0;
    if (*s == '-') {
        sign = -1;
        s++;
    }
    for (; *s; s++) {
        if (*s == '.') {
            if (seen_dot || !ndig)
                return 0;
            seen_dot = 1;
            continue;
        }
        if (*s < '0' || *s > '9')
            return 0;
        if (seen_dot) {
            if (frac)
                return 0;
            frac = 1;
        } else if (++ndig > 4) {
            return 0;
        }
        v = v * 10 + (*s - '0');
    }
    if (!ndig || (seen_dot && !frac))
        return 0;
    if (!frac)
        v *= 10;
    *out = sign * v;
    return 1;
}

static uint8_t is_cmd(const char *tok, PGM_P name)
{
    char ch;
    while ((ch = (char)pgm_read_byte(name++)) != 0)
        if (*tok++ != ch)
            return 0;
    return *tok == 0;
}

static int8_t hexval(char ch)
{
    if (ch >= '0' && ch <= '9') return (int8_t)(ch - '0');
    if (ch >= 'A' && ch <= 'F') return (int8_t)(ch - 'A' + 10);
    if (ch >= 'a' && ch <= 'f') return (int8_t)(ch - 'a' + 10);
    return -1;
}

static void update_limits(void)
{
    ctl.max_c = (uint16_t)cal_cmd_counts(&cal, ctl.max_dkPa);
    if (ctl.target > ctl.max_c)
        ctl.target = ctl.max_c;
}

static void out_limits(void)
{
    out_kdk(PSTR("max_kPa"), ctl.max_dkPa);
    out_kdk(PSTR("trip_kPa"), ctl.trip_dkPa);
    out_kv(PSTR("slew"), ctl.slew_cps);
    out_kv(PSTR("max_c"), ctl.max_c);
}

static void out_cal(void)
{
    out_kv(PSTR("cz"), (uint32_t)cal.cz);
    out_kv(PSTR("cs"), (uint32_t)cal.cs);
    out_kv(PSTR("mz"), (uint32_t)cal.mz);
    out_kv(PSTR("ms"), (uint32_t)cal.ms);
    out_cal_src();
}

static void drive(uint16_t counts)
{
    if (rtv_flag)
        counts = 0;
    hal_pwm_write(counts);
}

static void handle_rtv(void)
{
    if (rtv_flag) {
        rtv_flag = 0;
        cnt.rtv++;
        ctl_vent(&ctl);
        hal_pwm_write(0);
    }
}

#define MAX_ARGS 5

static void handle_frame(void)
{
    char *argv[MAX_ARGS];
    uint8_t argc = 0;
    uint32_t u;
    int32_t dk;

    reply_seq = -1;
    {   /* best-effort sequence number, for error replies */
        uint32_t s = 0;
        uint8_t i = 0;
        while (i < line_len && i < 5 && line[i] >= '0' && line[i] <= '9')
            s = s * 10 + (uint32_t)(line[i++] - '0');
        if (i > 0 && i < line_len && line[i] == ' ' && s <= 65535)
            reply_seq = (int32_t)s;
    }
    if (line_err) {
        if (line_err == 3) cnt.ovf++; else cnt.syn++;
        reply_err(line_err);
        return;
    }
    line[line_len] = 0;
    char *star = strrchr(line, '*');
    if (!star || (line + line_len) - star != 5) {
        cnt.syn++;
        reply_err(2);
        return;
    }
    uint16_t want = 0;
    for (uint8_t i = 1; i <= 4; i++) {
        int8_t h = hexval(star[i]);
        if (h < 0) {
            cnt.syn++;
            reply_err(2);
            return;
        }
        want = (uint16_t)((want << 4) | (uint8_t)h);
    }
    *star = 0;
    if (crc16(line, (uint16_t)(star - line)) != want) {
        cnt.crc++;
        reply_err(1);
        return;
    }
    if (reply_seq < 0 || strchr(line, '*')) {
        cnt.syn++;
        reply_err(2);
        return;
    }
    /* a valid frame: the host is alive */
    ctl_host_seen(&ctl, hal_millis());

    char *p = strchr(line, ' ') + 1;
    char *cmd = p;
    for (;;) {
        char *sp = strchr(p, ' ');
        if (!sp)
            break;
        *sp = 0;
        p = sp + 1;
        if (argc >= MAX_ARGS) {
            reply_err(5);
            return;
        }
        argv[argc++] = p;
    }

    if (is_cmd(cmd, PSTR("ID")) && argc == 0) {
        reply_ok();
        out_p(PSTR(" dev=" DEVICE_NAME " fw=" FW_VERSION));
        out_kv(PSTR("proto"), PROTO_VERSION);
        out_p(PSTR(" build=" BUILD_ID));
        out_reset();
        out_kv(PSTR("top"), PWM_TOP);
        out_kv(PSTR("max_c"), ctl.max_c);
        out_kdk(PSTR("max_kPa"), ctl.max_dkPa);
        out_kdk(PSTR("trip_kPa"), ctl.trip_dkPa);
        out_kv(PSTR("slew"), ctl.slew_cps);
        out_kv(PSTR("wd_ms"), ctl.wd_ms);
        out_cal_src();
    } else if (is_cmd(cmd, PSTR("ARM")) && argc == 0) {
        if (ctl_arm(&ctl)) {
            reply_err(6);
            return;
        }
        reply_ok();
        out_state();
    } else if ((is_cmd(cmd, PSTR("DIS")) || is_cmd(cmd, PSTR("VENT"))) && argc == 0) {
        ctl_vent(&ctl);
        drive(0);
        reply_ok();
        out_state();
    } else if (is_cmd(cmd, PSTR("SET"))) {
        int32_t counts;
        if (argc != 2) {
            reply_err(5);
            return;
        }
        if (is_cmd(argv[0], PSTR("C")) && parse_u32(argv[1], 65535, &u)) {
            counts = (int32_t)u;
        } else if (is_cmd(argv[0], PSTR("P")) && parse_dk(argv[1], &dk) && dk >= 0) {
            counts = dk > ctl.max_dkPa ? (int32_t)ctl.max_c + 1 : cal_cmd_counts(&cal, dk);
        } else {
            reply_err(5);
            return;
        }
        uint8_t e = ctl_set(&ctl, counts);
        if (e) {
            drive(ctl.out);
            reply_err(e);
            return;
        }
        reply_ok();
        out_kv(PSTR("target"), ctl.target);
    } else if (is_cmd(cmd, PSTR("CLR")) && argc == 0) {
        if (ctl_clear(&ctl, last_mon_dk)) {
            reply_err(6);
            return;
        }
        reply_ok();
        out_state();
    } else if (is_cmd(cmd, PSTR("HB")) && argc == 0) {
        reply_ok();
        out_kv(PSTR("t"), hal_millis());
    } else if (is_cmd(cmd, PSTR("ST")) && argc == 0) {
        reply_ok();
        out_state();
        out_p(PSTR(" faults="));
        out_hex(ctl.faults, 2);
        out_kv(PSTR("cmd"), ctl.out);
        out_kv(PSTR("target"), ctl.target);
        out_kv(PSTR("mon"), last_mon);
        out_kdk(PSTR("mon_kPa"), last_mon_dk);
        out_kv(PSTR("a1"), last_a1);
        out_kv(PSTR("t"), hal_millis());
        out_kv(PSTR("wd_ms"), ctl.wd_ms);
        out_kv(PSTR("hz"), stream_hz);
        out_kv(PSTR("crc"), cnt.crc);
        out_kv(PSTR("syn"), cnt.syn);
        out_kv(PSTR("ovf"), cnt.ovf);
        out_kv(PSTR("unk"), cnt.unk);
        out_kv(PSTR("rtv"), cnt.rtv);
        out_kv(PSTR("drop"), cnt.drop);
        out_reset();
        out_cal_src();
    } else if (is_cmd(cmd, PSTR("STREAM")) && argc == 1) {
        if (!parse_u32(argv[0], STREAM_MAX_HZ, &u)) {
            reply_err(5);
            return;
        }
        stream_hz = (uint16_t)u;
        tel_acc = 0;
        reply_ok();
        out_kv(PSTR("hz"), stream_hz);
    } else if (is_cmd(cmd, PSTR("LIM")) && (argc == 0 || argc == 3)) {
        if (argc == 3) {
            int32_t mx, tr;
            if (!parse_dk(argv[0], &mx) || mx < 0 || mx > LIMIT_MAX_DKPA_CAP ||
                !parse_dk(argv[1], &tr) || tr < 0 || tr > LIMIT_TRIP_DKPA_CAP ||
                !parse_u32(argv[2], 65535, &u) || u < 1) {
                reply_err(5);
                return;
            }
            ctl.max_dkPa = (int16_t)mx;
            ctl.trip_dkPa = (int16_t)tr;
            ctl.slew_cps = (uint16_t)u;
            update_limits();
        }
        reply_ok();
        out_limits();
    } else if (is_cmd(cmd, PSTR("WD")) && argc == 1) {
        if (!parse_u32(argv[0], HOST_WD_MAX_MS, &u) || u < HOST_WD_MIN_MS) {
            reply_err(5);
            return;
        }
        ctl.wd_ms = (uint16_t)u;
        reply_ok();
        out_kv(PSTR("wd_ms"), ctl.wd_ms);
    } else if (is_cmd(cmd, PSTR("CAL")) && (argc == 0 || argc == 4)) {
        if (argc == 4) {
            cal_t c;
            uint32_t v[4];
            for (uint8_t i = 0; i < 4; i++) {
                if (!parse_u32(argv[i], 99999, &v[i])) {
                    reply_err(5);
                    return;
                }
            }
            c.cz = (int32_t)v[0];
            c.cs = (int32_t)v[1];
            c.mz = (int32_t)v[2];
            c.ms = (int32_t)v[3];
            if (!cal_valid(&c)) {
                reply_err(5);
                return;
            }
            if (ctl.state == ST_ARMED) {
                reply_err(6);
                return;
            }
            if (!cal_store(&c)) {
                reply_err(8);
                return;
            }
            cal = c;
            cal_src_eeprom = 1;
            update_limits();
        }
        reply_ok();
        out_cal();
    } else if (is_cmd(cmd, PSTR("WDT")) && argc == 0) {
        ctl_vent(&ctl);
        drive(0);
        reply_ok();
        out_kv(PSTR("wdt"), 1);
        frame_end();
        while (tx_tail != tx_head)
            hal_tx_wait();
        hal_hang();
        return;
    } else {
        uint8_t known = is_cmd(cmd, PSTR("ID")) || is_cmd(cmd, PSTR("ARM")) ||
                        is_cmd(cmd, PSTR("DIS")) || is_cmd(cmd, PSTR("VENT")) ||
                        is_cmd(cmd, PSTR("CLR")) || is_cmd(cmd, PSTR("HB")) ||
                        is_cmd(cmd, PSTR("ST")) || is_cmd(cmd, PSTR("STREAM")) ||
                        is_cmd(cmd, PSTR("LIM")) || is_cmd(cmd, PSTR("WD")) ||
                        is_cmd(cmd, PSTR("CAL")) || is_cmd(cmd, PSTR("WDT"));
        if (!known)
            cnt.unk++;
        reply_err(known ? 5 : 4);
        return;
    }
    frame_end();
}

void app_poll(void)
{
    handle_rtv();
    while (rx_tail != rx_head) {
        uint8_t b = rx_buf[rx_tail];
        rx_tail = (uint8_t)((rx_tail + 1) & (RX_RING - 1));
        if (b == RT_VENT_BYTE) {
            handle_rtv();
            line_len = 0;
            line_err = 0;
            continue;
        }
        if (b == '\r')
            continue;
        if (b == '\n') {
            if (line_len || line_err)
                handle_frame();
            line_len = 0;
            line_err = 0;
            continue;
        }
        if (b == MARK_OVF) {
            line_err = 3;
            continue;
        }
        if (b < 0x20 || b > 0x7E) {
            if (!line_err)
                line_err = 2;
            continue;
        }
        if (line_len >= LINE_MAX) {
            line_err = 3;
            continue;
        }
        line[line_len++] = (char)b;
    }
}

uint8_t app_rx_pending(void)
{
    return rx_head != rx_tail || rtv_flag;
}

static void send_telemetry(void)
{
    uint16_t seq = tel_seq++;
    if (tx_free() < TELEMETRY_MAX_LEN) {
        cnt.drop++;
        return;
    }
    frame_begin('T');
    out_c(' ');
    out_u32(seq);
    out_c(' ');
    out_u32(hal_millis());
    out_c(' ');
    out_u32(ctl.out);
    out_c(' ');
    out_u32(last_mon);
    out_c(' ');
    out_dk(last_mon_dk);
    out_c(' ');
    out_u32(last_a1);
    out_c(' ');
    out_c(ctl_state_letter(&ctl));
    out_c(' ');
    out_hex(ctl.faults, 1 + (ctl.faults > 15));
    out_c(' ');
    out_u32((uint16_t)(cnt.crc + cnt.syn + cnt.ovf + cnt.unk));
    frame_end();
}

void app_tick(uint16_t mon_adc, uint16_t a1_adc)
{
    handle_rtv();
    last_mon = mon_adc;
    last_a1 = a1_adc;
    last_mon_dk = cal_mon_dkPa(&cal, mon_adc);
    drive(ctl_tick(&ctl, hal_millis(), last_mon_dk, mon_adc));
    if (stream_hz) {
        tel_acc += stream_hz;
        if (tel_acc >= 1000) {
            tel_acc -= 1000;
            send_telemetry();
        }
    }
}

void app_init(uint8_t reset_flags)
{
    hal_pwm_write(0);
    rx_head = rx_tail = 0;
    tx_head = tx_tail = 0;
    rtv_flag = 0;
    line_len = line_err = 0;
    memset(&cnt, 0, sizeof(cnt));
    stream_hz = tel_acc = tel_seq = 0;
    reset_cause = reset_flags;
    ctl_init(&ctl);
    cal_src_eeprom = cal_load(&cal);
    update_limits();
    last_mon = last_a1 = 0;
    last_mon_dk = cal_mon_dkPa(&cal, 0);
    frame_begin('B');
    out_p(PSTR(" dev=" DEVICE_NAME " fw=" FW_VERSION));
    out_kv(PSTR("proto"), PROTO_VERSION);
    out_reset();
    frame_end();
}

const ctl_t *app_ctl(void) { return &ctl; }
const cal_t *app_cal(void) { return &cal; }
const app_counters_t *app_counters(void) { return &cnt; }
uint8_t app_cal_from_eeprom(void) { return cal_src_eeprom; }
