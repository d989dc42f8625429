"""A Python emulator of the valve-controller board, behind a pseudo-terminal or TCP.

Its firmware (rig.link.emulator.firmware) speaks firmware/PROTOCOL.md byte for byte like
src/app.c + src/control.c + src/serial.c (same reply texts, same integer arithmetic, same
1 ms tick); its physical parts (rig.link.emulator.board: the analog inputs, the D9 command
filter, the auto-reset and its bootloader) are apart from it; this module is the board
that joins them: the line (a pty, or loopback TCP) at the UART's byte rate, the clock, the
transmit ring drained at the line's rate. `ValveLink` uses real pyserial against it. For
tests where simavr is absent, and for speed. The contract suite (tests/test_link_contract.py)
runs against it and against the real firmware in simavr.

    emu = Emulator(); emu.start(); emu.port   # "/dev/pts/N"
    emu.pwm_duty(); emu.set_analog_mV(0, 1000); emu.stop()

    python -m rig.link.emulator --serve       # a process of its own, like the simavr harness

`start(line="tcp")` serves the line on a loopback TCP socket instead (`port` is pyserial's
socket://127.0.0.1:PORT URL), one host at a time, the next when it leaves. `--serve` runs
the board in a process of its own and takes the simavr harness's control commands on stdin
(firmware/sim/harness.c: P, A CH MV, T, Q, and a few of its own): what the virtual rig and
the tests use, so that a loaded host process does not stop the board's clock with it.

`Emulator(dtr_reset_s=1.0)` (TCP line) models a Nano's auto-reset: every host that connects
(opens the port) resets the board, whose bootloader swallows the bytes sent for that long
before the firmware boots DISARMED with command 0 and prints its banner; meanwhile the
command holds its last value (no pull-down) or decays with `pulldown_tau_s` (a pull-down on
D9; board.PULLDOWN_TAU_S for firmware/README.md's 10 kOhm).
"""

from __future__ import annotations

import os
import select
import socket
import threading
import time
import tty

from rig.link import hardware as hw
from rig.link.emulator.board import (
    BOOT_OPTIBOOT_S,
    PULLDOWN_TAU_S,
    AnalogInputs,
    Bootloader,
    CommandFilter,
)
from rig.link.emulator.firmware import (  # the firmware's constants, re-exported
    FW_VERSION,
    KNOWN,
    LINE_MAX,
    MAX_ARGS,
    MON_LOST_SAMPLES,
    OVERPRESSURE_SAMPLES,
    REASONS,
    RST_BOR,
    RST_EXT,
    RST_POR,
    RST_WDT,
    RX_RING,
    RX_WINDOW,
    TELEMETRY_MAX_LEN,
    TX_RING,
    Firmware,
)

__all__ = ["Emulator", "Firmware", "PULLDOWN_TAU_S", "BOOT_OPTIBOOT_S", "FW_VERSION", "KNOWN"]
__all__ += ["LINE_MAX", "MAX_ARGS", "MON_LOST_SAMPLES", "OVERPRESSURE_SAMPLES", "REASONS"]
__all__ += ["RST_BOR", "RST_EXT", "RST_POR", "RST_WDT", "RX_RING", "RX_WINDOW"]
__all__ += ["TELEMETRY_MAX_LEN", "TX_RING"]


class Emulator(Firmware):
    def __init__(
        self,
        baud: int = hw.UART_BAUD,
        reset_cause: int = RST_POR,
        *,
        dtr_reset_s: float | None = None,
        pulldown_tau_s: float | None = None,
    ):
        self.baud = baud
        self._lock = threading.Lock()
        self.analog = AnalogInputs()
        self.command = CommandFilter(pulldown_tau_s, time.monotonic())
        self.bootloader = Bootloader(dtr_reset_s)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.stall_after_read_s = 0.0  # stall(): for tests
        self.master_fd = self.slave_fd = -1
        self._listen: socket.socket | None = None  # line "tcp": the listening socket
        self._conn: socket.socket | None = None  # and the host on it
        self.port = ""
        super().__init__(reset_cause)

    # ---- the board ----
    def start(self, line: str = "pty") -> Emulator:
        if line == "pty":
            if self.bootloader.enabled:
                raise ValueError("dtr_reset_s needs line 'tcp' (a pty's opening is not seen)")
            self.master_fd, self.slave_fd = os.openpty()
            tty.setraw(self.slave_fd)
            tty.setraw(self.master_fd)
            os.set_blocking(self.master_fd, False)
            self.port = os.ttyname(self.slave_fd)
        elif line == "tcp":
            self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listen.bind(("127.0.0.1", 0))
            self._listen.listen(1)
            self._listen.setblocking(False)
            self.port = f"socket://127.0.0.1:{self._listen.getsockname()[1]}"
        else:
            raise ValueError(f"line must be 'pty' or 'tcp', not {line!r}")
        self._stop.clear()
        self._t0 = time.monotonic()
        self._last_tx = self._t0
        self._thread = threading.Thread(target=self._run, name="softbend-emulator", daemon=True)
        self._thread.start()
        self._send_boot()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread:
            self._thread.join(2)
            self._thread = None
        if self._listen is not None:
            self._drop_host()
            self._listen.close()
            self._listen = None
        for fd in (self.master_fd, self.slave_fd):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master_fd = self.slave_fd = -1

    def _line_fd(self) -> int:
        """The host's end of the line, or -1 while no host is on it (TCP: take one waiting)."""
        if self._listen is not None and self._conn is None:
            try:
                self._conn, _ = self._listen.accept()
            except (BlockingIOError, OSError):
                return -1
            self._conn.setblocking(False)
            self._conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.master_fd = self._conn.fileno()
            if self.bootloader.enabled:  # the port opened: DTR resets the board
                with self._lock:
                    self._reset_now(time.monotonic())
        return self.master_fd

    def _drop_host(self) -> None:
        """TCP: the host closed the line; the next one may connect (a pty just stays)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None
            self.master_fd = -1

    unplug = stop  # closing the pty is what pulling the USB cable looks like to the host

    def _reset_now(self, now: float) -> None:
        """An external reset (under the lock): the MCU stops, D9 lets go, the UART's
        unsent bytes are lost, the bootloader runs for its window."""
        self.bootloader.reset(now)
        self.command.release(now)
        self.tx.clear()
        self.hang_until = None

    def stall(self, seconds: float) -> None:
        """Stop the board's loop for `seconds` right after it next reads host bytes, as a
        descheduled process stops an emulator inside it (tests): the ticks are replayed
        after, with those bytes shared out over them."""
        self.stall_after_read_s = float(seconds)

    def hang(self, seconds: float) -> None:
        """The MCU stops answering for `seconds`, then reboots as after its hardware
        watchdog (tests: "in the bootloader", "a hung MCU")."""
        with self._lock:
            self.hang_until = time.monotonic() + float(seconds)

    def pwm_duty(self) -> float:
        """The command the valve sees, as a duty (during a reset: held, or decaying)."""
        with self._lock:
            return self.command.duty(time.monotonic())

    def pwm_changed_at(self) -> float:
        """time.monotonic() of the last change of the command (to the loop's 0.5 ms)."""
        with self._lock:
            return self.command.changed_at

    def set_analog_mV(self, channel: int, mV: float) -> None:
        with self._lock:
            self.analog.set(channel, mV)

    def write_eeprom_record(self, cal: dict) -> None:
        with self._lock:
            super().write_eeprom_record(cal)

    def millis(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) - self._ms_offset

    # ---- the firmware's hooks ----
    def _adc(self, channel: int) -> int:
        return self.analog.adc(channel)

    def _restart_clock(self) -> None:
        super()._restart_clock()
        self._ms_offset = 0
        if hasattr(self, "_t0"):
            self._ms_offset = int((time.monotonic() - self._t0) * 1000)

    def _send_boot(self) -> None:
        with self._lock:
            self._banner()

    def _run(self) -> None:
        byte_s = 10.0 / self.baud
        credit = 0.0
        wire = bytearray()  # host -> device bytes still "on the line"
        rx_credit = 0.0
        last_rx = time.monotonic()
        while not self._stop.is_set():
            fd = self._line_fd()
            try:
                if fd >= 0 and len(wire) < 4096:  # a full line pushes back on the host's writes
                    r, _, _ = select.select([fd], [], [], 0.0005)
                    if r:
                        got = os.read(fd, 4096)
                        if not got and self._conn is not None:
                            self._drop_host()
                        wire += got
                        if got and self.stall_after_read_s:  # stall(): a descheduled process
                            time.sleep(self.stall_after_read_s)
                            self.stall_after_read_s = 0.0
                else:
                    time.sleep(0.0005)
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:  # the host end went away (EIO): keep running, as a Nano would
                if self._conn is not None:
                    self._drop_host()
                time.sleep(0.001)
            now = time.monotonic()
            # host -> device at the line's byte rate, like the Nano's UART receiver
            rx_credit = rx_credit + (now - last_rx) / byte_s if wire else 0.0
            last_rx = now
            n = min(len(wire), int(rx_credit))
            data = bytes(wire[:n])
            del wire[:n]
            rx_credit -= n
            with self._lock:
                if self.bootloader.until is not None:
                    if self.bootloader.done(now):  # the bootloader starts the firmware
                        self._reset_cause = RST_EXT
                        self._boot()
                        self._banner()
                    else:  # the bootloader takes the host's bytes; the firmware is not run
                        self.bootloader.swallowed += len(data)
                        self._last_tx = now
                        credit = 0.0
                        continue
                if self.hang_until is not None:
                    if now >= self.hang_until:  # the hardware watchdog bites: reboot
                        self._reset_cause = RST_WDT
                        self._boot()
                        self._banner()
                    else:
                        data = b""
                # device -> host at the line's byte rate: the line time since the last
                # pass is shared out over the ticks run now (a stall is caught up with the
                # UART draining as the ticks replay); an idle line banks no credit
                line_bytes = (now - self._last_tx) / byte_s
                self._last_tx = now
                if self.hang_until is None:
                    due = self.millis() - self._last_tick
                    if due <= 0:
                        if data:
                            self._rx_bytes(data)
                        self._poll()
                        credit = min(credit + line_bytes, TX_RING)
                    # a stall is replayed tick by tick: the bytes that arrived meanwhile
                    # are shared out over the ticks, with the UART draining between them
                    per_tick = line_bytes / due if due > 0 else 0.0
                    chunk = -(-len(data) // due) if due > 0 else 0
                    for i in range(max(0, due)):
                        self._last_tick += 1
                        if data:
                            self._rx_ms = self._last_tick
                            self._rx_bytes(data[i * chunk : (i + 1) * chunk])
                            self._rx_ms = None
                        self._tick(self._last_tick)
                        self._poll()
                        credit += per_tick  # real line time: never capped
                        credit -= self._transmit(credit)
                else:
                    credit = min(credit + line_bytes, TX_RING)
                self.command.drive(self.out / hw.PWM_COUNTS, time.monotonic())
                credit -= self._transmit(credit)
                if not self.tx:
                    credit = min(credit, 1.0)

    def _transmit(self, credit: float) -> int:
        n = int(credit)
        if n <= 0 or not self.tx or self.master_fd < 0:
            return 0  # no host on a TCP line yet: the bytes wait in the ring
        try:
            written = os.write(self.master_fd, bytes(self.tx[:n]))
        except BlockingIOError:
            return 0
        except OSError:  # the host went away (a TCP peer; a pty's is EIO, kept as it was)
            if self._conn is not None:
                self._drop_host()
            return 0
        del self.tx[:written]
        return written
