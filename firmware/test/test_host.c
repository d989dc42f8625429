/* Host unit tests (gcc, ASan/UBSan) of the portable firmware core: CRC, framing and
 * parser, state machine, limits, slew, watchdog, calibration in EEPROM. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../src/app.h"
#include "../src/cal.h"
#include "../src/config.h"
#include "../src/control.h"
#include "../src/crc16.h"
#include "../src/hal.h"

/* ---- fake board ---- */
static uint32_t now_ms;
static uint16_t pwm = 0xFFFF;
static char txcap[1 << 16];
static size_t txlen;
static uint8_t eeprom[1024];
static int hung;

void hal_pwm_write(uint16_t counts) { pwm = counts; }
uint32_t hal_millis(void) { return now_ms; }
static void drain(void)
{
    uint8_t b;
    while (app_tx_pop(&b)) {
        if (txlen < sizeof(txcap) - 1)
            txcap[txlen++] = (char)b;
    }
    txcap[txlen] = 0;
}
void hal_tx_kick(void) {}
void hal_tx_wait(void) { drain(); }
void hal_eeprom_read(uint16_t a, void *d, uint8_t n) { memcpy(d, eeprom + a, n); }
void hal_eeprom_write(uint16_t a, const void *s, uint8_t n) { memcpy(eeprom + a, s, n); }
void hal_hang(void) { hung = 1; }

/* ---- helpers ---- */
static int failures, checks;
#define CHECK(cond)                                                                     \
    do {                                                                                \
        checks++;                                                                       \
        if (!(cond)) {                                                                  \
            failures++;                                                                 \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond);   \
        }                                                                               \
    } while (0)

static void feed(const char *s, size_t n)
{
    /* the main loop polls far faster than bytes arrive: poll every 16 bytes */
    for (size_t i = 0; i < n; i++) {
        app_rx_byte((uint8_t)s[i]);
        if ((i & 15) == 15) {
            app_poll();
            drain();
        }
    }
    app_poll();
    drain();
}

static void send_raw(const char *s) { feed(s, strlen(s)); }

static uint16_t seqno = 1;
/* send a framed request, return the reply body (without CRC), "" if none */
static char reply[512];
static const char *req(const char *body_fmt)
{
    char body[128], frame[160];
    snprintf(body, sizeof body, "%u %s", seqno++, body_fmt);
    snprintf(frame, sizeof frame, "%s*%04X\n", body, crc16(body, (uint16_t)strlen(body)));
    txlen = 0;
    send_raw(frame);
    reply[0] = 0;
    /* find the R line */
    char *p = txcap;
    while (p && *p) {
        char *nl = strchr(p, '\n');
        if (!nl)
            break;
        if (*p == 'R') {
            char *star = strrchr(p, '*');
            CHECK(star && star < nl);
            size_t n = (size_t)(star - p);
            unsigned crc = 0;
            sscanf(star + 1, "%4X", &crc);
            CHECK(crc == crc16(p, (uint16_t)n));
            memcpy(reply, p, n);
            reply[n] = 0;
            break;
        }
        p = nl + 1;
    }
    return reply;
}

static int count_lines(char kind)
{
    int n = 0;
    char *p = txcap;
    if (*p == kind)
        n++;
    while ((p = strchr(p, '\n')) != NULL) {
        p++;
        if (*p == kind)
            n++;
    }
    return n;
}

static void tick(int ms, uint16_t mon, uint16_t a1)
{
    for (int i = 0; i < ms; i++) {
        now_ms++;
        app_tick(mon, a1);
        drain();
    }
}

#define MON0 205 /* 1.0 V -> 0 kPa */

static void boot(void)
{
    now_ms = 0;
    txlen = 0;
    app_init(RST_POR);
    drain();
}

static void test_crc(void)
{
    CHECK(crc16("123456789", 9) == 0x29B1);
    CHECK(crc16("", 0) == 0xFFFF);
}

static void test_boot_and_id(void)
{
    boot();
    CHECK(strncmp(txcap, "B dev=softbend fw=" FW_VERSION " proto=1 reset=POR*", 34) == 0);
    CHECK(pwm == 0);
    CHECK(app_ctl()->state == ST_DISARMED);
    const char *r = req("ID");
    CHECK(strstr(r, " OK dev=softbend ") != NULL);
    CHECK(strstr(r, " proto=1 ") != NULL);
    CHECK(strstr(r, " max_kPa=30.0 ") != NULL);
    CHECK(strstr(r, " trip_kPa=36.0 ") != NULL);
    CHECK(strstr(r, " max_c=137 ") != NULL); /* 30 kPa * 4.551 = 136.5 -> 137 */
    CHECK(strstr(r, " cal=default") != NULL);
    CHECK(strstr(r, " top=4095 ") != NULL);
}

static void test_states(void)
{
    boot();
    tick(5, MON0, 0);
    CHECK(strstr(req("SET C 50"), "ERR 6 state"));
    CHECK(strstr(req("ARM"), "OK state=A"));
    CHECK(strstr(req("SET C 50"), "OK target=50"));
    tick(10, MON0, 0); /* slew 1000 counts/s: 1 count per ms */
    CHECK(app_ctl()->out == 10 && pwm == 10);
    tick(100, MON0, 0);
    CHECK(pwm == 50);
    CHECK(strstr(req("SET C 20"), "OK target=20"));
    tick(5, MON0, 0);
    CHECK(pwm == 45);
    CHECK(strstr(req("DIS"), "OK state=D"));
    CHECK(pwm == 0);
    CHECK(strstr(req("ARM"), "OK"));
    CHECK(strstr(req("SET P 10.0"), "OK target=46"));
    CHECK(strstr(req("SET P 10.05"), "ERR 5"));
    CHECK(strstr(req("SET P -1"), "ERR 5"));
    CHECK(strstr(req("SET X 1"), "ERR 5"));
    CHECK(strstr(req("SET C"), "ERR 5"));
    CHECK(strstr(req("VENT"), "OK state=D"));
    CHECK(pwm == 0);
    CHECK(strstr(req("FOO"), "ERR 4 unknown"));
    CHECK(strstr(req("ID 1"), "ERR 5 arg"));
    CHECK(app_counters()->unk == 1);
}

static void test_max_command_latches(void)
{
    boot();
    req("ARM");
    CHECK(strstr(req("SET C 138"), "ERR 7 limit"));
    CHECK(app_ctl()->state == ST_FAULT && (app_ctl()->faults & F_MAX_CMD) && pwm == 0);
    CHECK(strstr(req("ARM"), "ERR 6"));
    tick(2000, MON0, 0);
    CHECK(app_ctl()->state == ST_FAULT);
    CHECK(strstr(req("ST"), "state=F faults=02 "));
    CHECK(strstr(req("CLR"), "OK state=D"));
    CHECK(strstr(req("ARM"), "OK"));
    CHECK(strstr(req("SET P 30.1"), "ERR 7"));
    CHECK(app_ctl()->state == ST_FAULT);
    req("CLR");
    req("ARM");
    CHECK(strstr(req("SET C 137"), "OK target=137"));
}

static void test_host_watchdog(void)
{
    boot();
    CHECK(strstr(req("WD 99"), "ERR 5"));
    CHECK(strstr(req("WD 5001"), "ERR 5"));
    CHECK(strstr(req("WD 200"), "OK wd_ms=200"));
    tick(1000, MON0, 0); /* disarmed: silence is fine */
    CHECK(app_ctl()->state == ST_DISARMED);
    req("ARM");
    req("SET C 100");
    tick(200, MON0, 0);
    CHECK(app_ctl()->state == ST_ARMED && pwm > 0);
    tick(1, MON0, 0);
    CHECK(app_ctl()->state == ST_FAULT && app_ctl()->faults == F_HOST_WD && pwm == 0);
    /* heartbeats keep it armed */
    req("CLR");
    req("ARM");
    for (int i = 0; i < 20; i++) {
        tick(150, MON0, 0);
        CHECK(strstr(req("HB"), "OK t="));
    }
    CHECK(app_ctl()->state == ST_ARMED);
}

static void test_overpressure(void)
{
    boot();
    req("ARM");
    req("SET C 100");
    /* 36 kPa trip: monitor counts = 204.8 + 0.91*kPa -> 36.0 kPa = 237.6; 238 -> 36.3 kPa */
    tick(2, 238, 0);
    CHECK(app_ctl()->state == ST_ARMED);
    tick(1, 237, 0); /* 35.2 kPa: run broken */
    tick(2, 238, 0);
    CHECK(app_ctl()->state == ST_ARMED);
    tick(1, 238, 0);
    CHECK(app_ctl()->state == ST_FAULT && app_ctl()->faults == F_OVERPRESSURE && pwm == 0);
    CHECK(strstr(req("CLR"), "ERR 6")); /* still over */
    tick(1, MON0, 0);
    CHECK(strstr(req("CLR"), "OK"));
    /* in any state */
    tick(3, 300, 0);
    CHECK(app_ctl()->state == ST_FAULT);
}

static void test_monitor_lost(void)
{
    boot();
    tick(10, 0, 0); /* disarmed: a missing monitor is not a fault yet */
    CHECK(app_ctl()->state == ST_DISARMED);
    req("ARM");
    req("SET C 50");
    tick(2, 101, 0);
    CHECK(app_ctl()->state == ST_ARMED);
    tick(1, 102, 0); /* 0.5 V: run broken */
    tick(2, 0, 0);
    CHECK(app_ctl()->state == ST_ARMED);
    tick(1, 0, 0);
    CHECK(app_ctl()->state == ST_FAULT && app_ctl()->faults == F_MON_LOST && pwm == 0);
    CHECK(strstr(req("ST"), "faults=08 "));
    CHECK(strstr(req("CLR"), "OK"));
}

static void test_framing_errors(void)
{
    boot();
    txlen = 0;
    send_raw("1 ARM*0000\n");
    CHECK(strstr(txcap, "R 1 ERR 1 crc*"));
    CHECK(app_ctl()->state == ST_DISARMED);
    txlen = 0;
    send_raw("2 ARM\n");
    CHECK(strstr(txcap, "R 2 ERR 2 syntax*"));
    txlen = 0;
    send_raw("ARM*1234\n");
    CHECK(strstr(txcap, "R - ERR 1 crc*"));
    txlen = 0;
    send_raw("\n\r\n"); /* empty lines: no reply */
    CHECK(txlen == 0);
    txlen = 0;
    send_raw("3 A\x05RM*1234\n");
    CHECK(strstr(txcap, "R 3 ERR 2 syntax*"));
    txlen = 0;
    char longl[200];
    memset(longl, 'A', sizeof longl);
    longl[0] = '4';
    longl[1] = ' ';
    longl[199] = '\n';
    feed(longl, sizeof longl);
    CHECK(strstr(txcap, "R 4 ERR 3 overflow*"));
    /* a good frame with lower-case CRC */
    char body[] = "5 ST";
    char fr[32];
    snprintf(fr, sizeof fr, "%s*%04x\r\n", body, crc16(body, 4));
    txlen = 0;
    send_raw(fr);
    CHECK(strstr(txcap, "R 5 OK state=D"));
    const app_counters_t *c = app_counters();
    CHECK(c->crc == 2 && c->syn == 2 && c->ovf == 1);
    /* valid CRC, bad seq */
    char b2[] = "x ST";
    snprintf(fr, sizeof fr, "%s*%04X\n", b2, crc16(b2, 4));
    txlen = 0;
    send_raw(fr);
    CHECK(strstr(txcap, "R - ERR 2 syntax"));
}

static void test_rx_overrun_marks_line(void)
{
    boot();
    /* fill the RX ring without polling: later bytes are lost, the line is flagged */
    char body[] = "7 ARM";
    char fr[32];
    snprintf(fr, sizeof fr, "%s*%04X\n", body, crc16(body, 5));
    for (int i = 0; i < RX_RING + 10; i++)
        app_rx_byte('9');
    txlen = 0;
    app_poll();
    app_rx_byte('\n');
    for (size_t i = 0; i < strlen(fr); i++)
        app_rx_byte((uint8_t)fr[i]);
    app_poll();
    drain();
    CHECK(strstr(txcap, "ERR 3 overflow"));
    CHECK(strstr(txcap, "R 7 OK state=A"));
}

static void test_realtime_vent(void)
{
    boot();
    req("ARM");
    req("SET C 100");
    tick(50, MON0, 0);
    CHECK(pwm == 50);
    txlen = 0;
    app_rx_byte('1');
    app_rx_byte(' ');
    app_rx_byte('S');
    app_rx_byte('!');
    CHECK(pwm == 0); /* at once, in the interrupt */
    app_rx_byte('T');
    app_rx_byte('\n');
    app_poll();
    tick(5, MON0, 0);
    CHECK(pwm == 0 && app_ctl()->state == ST_DISARMED);
    CHECK(strstr(txcap, "R 1") == NULL); /* partial frame discarded without reply */
    CHECK(strstr(txcap, "R - ERR 2") != NULL); /* the tail "T" is its own bad line */
    CHECK(app_counters()->rtv == 1);
    /* a FAULT stays FAULT */
    req("ARM");
    req("SET C 999");
    send_raw("!");
    CHECK(app_ctl()->state == ST_FAULT);
}

static void test_telemetry(void)
{
    boot();
    CHECK(strstr(req("STREAM 501"), "ERR 5"));
    CHECK(strstr(req("STREAM 200"), "OK hz=200"));
    txlen = 0;
    tick(1000, 300, 512);
    int n = count_lines('T');
    CHECK(n == 200);
    CHECK(strncmp(txcap, "T 0 ", 4) == 0);
    /* monitor 300 -> (3000-2048)*1000/910 = 1046.2 -> 104.6 kPa; and FAULT by now */
    CHECK(strstr(txcap, " 300 104.6 512 F 4 ") != NULL);
    req("STREAM 333");
    txlen = 0;
    tick(3000, MON0, 0);
    CHECK(count_lines('T') == 999);
    req("STREAM 0");
    txlen = 0;
    tick(100, MON0, 0);
    CHECK(count_lines('T') == 0);
}

static void test_limits(void)
{
    boot();
    CHECK(strstr(req("LIM"), "OK max_kPa=30.0 trip_kPa=36.0 slew=1000 max_c=137"));
    CHECK(strstr(req("LIM 30.1 36 100"), "ERR 5"));
    CHECK(strstr(req("LIM 20 36.1 100"), "ERR 5"));
    CHECK(strstr(req("LIM 20 25 0"), "ERR 5"));
    CHECK(strstr(req("LIM 20 25.5 4000"), "OK max_kPa=20.0 trip_kPa=25.5 slew=4000 max_c=91"));
    req("ARM");
    CHECK(strstr(req("SET C 91"), "OK"));
    tick(10, MON0, 0);
    CHECK(pwm == 40);
    CHECK(strstr(req("SET C 92"), "ERR 7"));
}

static void test_calibration(void)
{
    memset(eeprom, 0xFF, sizeof eeprom);
    boot();
    CHECK(!app_cal_from_eeprom());
    CHECK(strstr(req("CAL"), "OK cz=0 cs=4551 mz=2048 ms=910 cal=default"));
    const char *rr = req("CAL 10 5000 2000 900");
    CHECK(strstr(rr, "OK cz=10 cs=5000 mz=2000 ms=900 cal=eeprom"));
    if (!strstr(rr, "OK cz=10"))
        fprintf(stderr, "reply: %s\n", rr);
    CHECK(strstr(req("CAL 0 0 2000 900"), "ERR 5"));
    CHECK(strstr(req("CAL 1 2 3"), "ERR 5"));
    req("ARM");
    CHECK(strstr(req("CAL 10 5000 2000 900"), "ERR 6"));
    boot(); /* reset: read back from EEPROM */
    CHECK(app_cal_from_eeprom());
    CHECK(app_cal()->cz == 10 && app_cal()->cs == 5000 && app_cal()->mz == 2000);
    CHECK(strstr(req("ID"), "cal=eeprom"));
    /* one flipped bit: defaults and the flag, never garbage */
    eeprom[5] ^= 0x10;
    boot();
    CHECK(!app_cal_from_eeprom());
    CHECK(app_cal()->cs == CAL_DEF_CS && app_cal()->ms == CAL_DEF_MS);
    /* valid CRC but insane values are refused too */
    cal_record_t r;
    cal_t bad = {0, 0, 0, 0};
    cal_to_record(&bad, &r);
    memcpy(eeprom, &r, sizeof r);
    boot();
    CHECK(!app_cal_from_eeprom());
    memset(eeprom, 0xFF, sizeof eeprom);
    /* conversions */
    cal_t c;
    cal_defaults(&c);
    CHECK(cal_cmd_counts(&c, 0) == 0);
    CHECK(cal_cmd_counts(&c, 9000) == 4096);
    CHECK(cal_cmd_counts(&c, 20000) == 4096);
    CHECK(cal_mon_dkPa(&c, 205) == 2);
    CHECK(cal_mon_dkPa(&c, 1023) == 8991);
    CHECK(cal_mon_dkPa(&c, 0) == -2251);
}

static void test_hw_watchdog_selftest(void)
{
    boot();
    req("ARM");
    req("SET C 100");
    tick(20, MON0, 0);
    hung = 0;
    CHECK(strstr(req("WDT"), "OK wdt=1"));
    CHECK(hung && pwm == 0);
    now_ms = 0;
    txlen = 0;
    app_init(RST_WDT);
    drain();
    CHECK(strstr(txcap, "reset=WDT*"));
    CHECK(strstr(req("ID"), "reset=WDT "));
    CHECK(pwm == 0 && app_ctl()->state == ST_DISARMED);
}

static void test_fuzz(void)
{
    boot();
    srand(1234);
    static char buf[4096];
    size_t total = 0;
    while (total < 300000) {
        size_t n = (size_t)(rand() % (int)sizeof buf);
        for (size_t i = 0; i < n; i++) {
            int k = rand() % 10;
            buf[i] = (char)(k < 7 ? rand() % 256 : (k < 8 ? '\n' : "0123456789 *ARMSETC"[rand() % 19]));
        }
        txlen = 0;
        feed(buf, n);
        tick(1, MON0, 0);
        total += n;
        CHECK(app_ctl()->state != ST_ARMED);
        if (failures)
            break;
    }
    CHECK(pwm == 0);
    send_raw("\n");
    CHECK(strstr(req("ID"), "OK dev=softbend"));
    const app_counters_t *c = app_counters();
    CHECK(c->crc + c->syn + c->ovf > 100);
}

int main(void)
{
    memset(eeprom, 0xFF, sizeof eeprom);
    test_crc();
    test_boot_and_id();
    test_states();
    test_max_command_latches();
    test_host_watchdog();
    test_overpressure();
    test_monitor_lost();
    test_framing_errors();
    test_rx_overrun_marks_line();
    test_realtime_vent();
    test_telemetry();
    test_limits();
    test_calibration();
    test_hw_watchdog_selftest();
    test_fuzz();
    printf("host tests: %d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
