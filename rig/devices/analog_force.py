"""A force signal on the firmware's A1 input (an amplifier's analog output), read from the
valve link's telemetry (`a1_counts`, 10-bit ADC).

force_N = (a1_counts - zero_counts) * N_per_count
"""

from __future__ import annotations

import time


class AnalogForce:
    def __init__(
        self,
        valve,
        *,
        N_per_count: float = 50.0 / 512,
        zero_counts: float = 512.0,
        sign: float = 1.0,
    ):
        self.valve = valve
        self.N_per_count = N_per_count
        self.zero_counts = zero_counts
        self.sign = sign
        self.error: str | None = None

    def latest(self) -> tuple[float, float] | None:
        st = self.valve.latest()
        if st is None or st.a1_counts is None:
            return None
        return st.t, self.sign * (st.a1_counts - self.zero_counts) * self.N_per_count

    def age_s(self) -> float:
        r = self.latest()
        return float("inf") if r is None else time.monotonic() - r[0]

    def zero(self, samples: int = 10, interval_s: float = 0.05) -> None:
        vals = []
        for _ in range(samples):
            st = self.valve.latest()
            if st is not None and st.a1_counts is not None:
                vals.append(st.a1_counts)
            time.sleep(interval_s)
        if vals:
            self.zero_counts = sum(vals) / len(vals)

    def describe(self) -> dict:
        return {
            "type": "force sensor",
            "model": "analog force on firmware A1",
            "N_per_count": self.N_per_count,
            "zero_counts": self.zero_counts,
            "sign": self.sign,
        }

    def close(self) -> None:
        pass
