"""`softbend console PORT`: an interactive terminal on the valve firmware.

Type commands as in firmware/PROTOCOL.md without sequence number or CRC (`ID`, `ARM`,
`SET P 12.5`, `ST`, `STREAM 10`; upper or lower case); the console adds both, and prints
replies, telemetry and boot banners readably. `help` lists the commands. While the device
is armed the console sends heartbeats on its own (shown when it arms), so the host-silence
watchdog stays fed while a person types; `hb off` stops them (to watch the watchdog trip).
A state change the person did not ask for (a FAULT) is printed when it happens. `!` alone
sends the real-time vent byte. `quit` or Ctrl-D leaves: the console vents, disarms and
reports the state the device is really in.
"""

from __future__ import annotations

import os
import sys
import threading

from rig.errors import BadInput

HELP = """commands (sequence number and CRC are added for you; case does not matter):
  ID                      who is there (firmware, limits, reset cause)
  ST                      status: state, faults, command, monitor, counters
  ARM / DIS / VENT / CLR  arm; disarm; vent; clear a latched FAULT
  SET P 12.5              pressure in kPa, at most one decimal (0 to max_kPa)
  SET C 40                valve command in PWM counts (0 to max_c)
  HB                      one heartbeat by hand
  STREAM 10               telemetry at 10 Hz (0 stops it)
  WD 500                  host-silence watchdog in ms (100-5000)
  LIM [MAXK TRIPK SLEW]   read or lower the limits
  CAL [CZ CS MZ MS]       read or write the calibration (only within its bounds)
  WDT                     hardware-watchdog self-test (the device resets)
console: help, hb on|off (automatic heartbeats), ! (real-time vent byte), quit"""

KNOWN = {"ID", "ARM", "DIS", "VENT", "SET", "CLR", "HB", "ST", "STREAM", "LIM", "WD", "CAL", "WDT"}
ALIASES = {"STATUS": "ST", "STOP": "VENT", "IDENTIFY": "ID", "CLEAR": "CLR"}


def register(subparsers) -> None:
    p = subparsers.add_parser("console", help="interactive terminal on the valve firmware")
    p.add_argument("port", metavar="PORT", help="serial port (or a simulated pty)")
    p.add_argument("--baud", type=int, default=115200, help="line rate (baud)")
    p.add_argument("--quiet-telemetry", action="store_true", help="do not print telemetry")
    p.set_defaults(func=run)


def format_reply(reply, number=None) -> str:
    """A reply as `[N] OK  k=v ...` (N: the console's command number, else the wire seq)."""
    n = number if number is not None else ("-" if reply.seq is None else reply.seq)
    if reply.ok:
        fields = "  ".join(f"{k}={v}" for k, v in reply.fields.items())
        return f"[{n}] OK  {fields}".rstrip()
    return f"[{n}] ERR {reply.code} ({reply.reason})"


def format_telemetry(t) -> str:
    from rig.link.protocol import fault_names

    faults = ",".join(fault_names(t.faults)) or "-"
    return (
        f"T#{t.seq:<5d} t={t.t_mcu_ms / 1000:9.3f}s cmd={t.command_counts:4d} "
        f"mon={t.monitor_counts:4d} ({t.monitor_kPa:6.1f} kPa) a1={t.a1_counts:4d} "
        f"{t.state:<8s} faults={faults} errors={t.errors}"
    )


def parse_command(text: str) -> tuple[list[str] | None, str | None]:
    """(tokens to send, None) or (None, a hint for the person): the forms people type."""
    parts = text.split()
    cmd = parts[0].upper()
    cmd = ALIASES.get(cmd, cmd)
    args = parts[1:]
    if cmd == "SET":
        if len(args) == 1:
            return None, (
                f"SET needs a unit: SET P {args[0]} for {args[0]} kPa, or SET C {args[0]} "
                "for PWM counts"
            )
        if args:
            args[0] = args[0].upper()
            if len(args) == 3 and args[0] == "P" and args[2].lower() == "kpa":
                args = args[:2]  # "SET P 10 kPa"
            if args[0] == "P" and len(args) == 2 and args[1].lower().endswith("kpa"):
                args[1] = args[1][:-3]  # "SET P 10kPa"
    if cmd not in KNOWN and parts[0].upper() not in KNOWN:
        return [parts[0], *args], None  # sent as typed: the device answers ERR 4
    return [cmd, *args], None


class _Watch:
    """Prints state changes nobody typed (a FAULT latching) and keeps the known state.

    While heartbeats run it polls ST every 0.5 s; with `hb off` it must not talk (any valid
    frame feeds the watchdog), so it reads the telemetry instead (the console streams 5 Hz
    for that if nothing streams)."""

    def __init__(self, link, say):
        self.link, self.say = link, say
        self.state = None
        self.faults: list[str] = []
        self.quiet = False  # heartbeats off: telemetry only
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="console-watch", daemon=True)

    def start(self):
        self._t.start()

    def stop(self):
        self._stop.set()
        self._t.join(2)

    def seen(self, state: str | None, faults: list[str] | None = None) -> None:
        if state:
            self.state = state
        if faults is not None:
            self.faults = faults

    def _observe(self):
        from rig.link.link import LinkError
        from rig.link.protocol import fault_names

        if self.quiet:
            t = self.link.latest_telemetry
            return (t.state, fault_names(t.faults), t.command_counts) if t else None
        try:
            st = self.link.status()
        except LinkError:
            return None
        return st["state"], st["fault_names"], st["command_counts"]

    def _run(self):
        while not self._stop.wait(0.1 if self.quiet else 0.5):
            seen = self._observe()
            if seen is None:
                continue
            state, faults, cmd = seen
            if state != self.state or faults != self.faults:
                if self.state is not None:
                    why = f" ({', '.join(faults)})" if faults else ""
                    self.say(f"(device now {state}{why}, valve command {cmd})")
                self.seen(state, faults)


def _final_state(link) -> str:
    """Vent and disarm, then ask the device what it is really in."""
    from rig.link.link import LinkError

    try:
        link.vent()
        st = link.status()
    except LinkError as exc:
        return f"no answer from the device ({exc}): its state is unknown"
    faults = f" ({', '.join(st['fault_names'])})" if st["fault_names"] else ""
    vented = "vented" if st["command_counts"] == 0 else f"command {st['command_counts']} counts"
    return f"device {st['state']}{faults}, valve {vented}"


def run(args) -> int:
    from rig.link.link import DeviceError, LinkError, ValveLink
    from rig.link.protocol import STATES

    out_lock = threading.Lock()

    def say(text: str) -> None:
        with out_lock:
            print(text, flush=True)

    from rig.link.link import is_url

    # a missing device is bad input, like `firmware flash` (a pyserial URL such as the
    # virtual rig's socket://127.0.0.1:PORT is opened as it is)
    if not is_url(args.port) and not os.path.exists(args.port):
        raise BadInput(f"port {args.port} does not exist (is the Nano plugged in?)")
    link = ValveLink(args.port, args.baud)  # its heartbeat thread keeps the watchdog fed
    if not args.quiet_telemetry:
        link.add_telemetry_listener(lambda t: say(format_telemetry(t)))
    ident = link.identify
    say(
        f"connected to {ident['device']} fw {ident['firmware_version']} proto "
        f"{ident['protocol_version']} build {ident['build_id']} reset {ident['reset_cause']}"
    )
    say("type commands without seq/CRC (ID, ARM, SET P 12.5, ST, VENT); 'help' lists them")
    watch = _Watch(link, say)
    watch.seen(link.status()["state"])
    watch.start()
    number = 0
    streaming_for_watch = False
    try:
        for line in sys.stdin:
            text = line.strip()
            if not text:
                continue
            low = text.lower()
            if low in ("quit", "exit", "q"):
                break
            if low in ("help", "?", "h"):
                say(HELP)
                continue
            if low in ("hb off", "hb on"):
                off = low == "hb off"
                link.pause_heartbeat(off)
                watch.quiet = off
                if off and link.status()["stream_hz"] == 0:
                    link.set_stream_hz(5)  # to see the trip without feeding the watchdog
                    streaming_for_watch = True
                elif not off and streaming_for_watch:
                    link.set_stream_hz(0)
                    streaming_for_watch = False
                say(
                    "(automatic heartbeats and status polls off: an armed device trips its "
                    "watchdog; watching the telemetry)"
                    if off
                    else f"(automatic heartbeats on, every {link._hb_interval() * 1000:.0f} ms)"
                )
                continue
            if text == "!":
                link.vent_now()
                say("(real-time vent byte sent)")
                continue
            tokens, hint = parse_command(text)
            if hint:
                say(f"not sent: {hint}")
                continue
            number += 1
            try:
                reply = link.request(tokens[0], *tokens[1:], timeout_s=1.0)
            except DeviceError as exc:
                reply = exc.reply
            except (LinkError, ValueError) as exc:
                say(f"[{number}] {exc}")
                continue
            say(format_reply(reply, number))
            if reply.ok and "state" in reply.fields:
                watch.seen(STATES.get(reply.fields["state"], reply.fields["state"]))
            if reply.ok and tokens[0].upper() == "ARM":
                say(
                    f"(armed: the console heartbeats every {link._hb_interval() * 1000:.0f} ms "
                    "so the host watchdog stays fed; 'hb off' stops that)"
                )
    except KeyboardInterrupt:
        pass
    finally:
        watch.stop()
        state = _final_state(link)
        link.close()
        say(f"closed: {state}")
    return 0
