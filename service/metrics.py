"""Prometheus metrics, in the text exposition format 0.0.4, written by hand.

A few counters, gauges and histograms need no client library; the lock makes
them safe to update from the planning threads.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Sequence

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

LATENCY_BUCKETS_S = (0.005, 0.01, 0.025, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
SIMULATION_BUCKETS = (0, 10, 100, 300, 1_000, 3_000, 10_000, 30_000, 100_000, 300_000, 1_000_000)


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


def _labels(names: Sequence[str], values: Sequence[str], extra: str = "") -> str:
    parts = [f'{n}="{_escape(v)}"' for n, v in zip(names, values, strict=True)]
    if extra:
        parts.append(extra)
    return "{" + ",".join(parts) + "}" if parts else ""


def _number(value: float) -> str:
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    if float(value).is_integer():
        return str(int(value))
    return repr(float(value))


class Histogram:
    def __init__(self, name: str, help_text: str, buckets: Sequence[float],
                 label_names: Sequence[str] = ()) -> None:
        self.name, self.help, self.buckets = name, help_text, tuple(buckets)
        self.label_names = tuple(label_names)
        self._series: dict[tuple[str, ...], list[float]] = {}
        self._lock = threading.Lock()

    def observe(self, value: float, *labels: str) -> None:
        with self._lock:
            series = self._series.setdefault(labels, [0.0] * (len(self.buckets) + 2))
            for i, bound in enumerate(self.buckets):
                if value <= bound:
                    series[i] += 1
            series[-2] += 1  # count
            series[-1] += value  # sum

    def render(self) -> Iterable[str]:
        yield f"# HELP {self.name} {self.help}"
        yield f"# TYPE {self.name} histogram"
        with self._lock:
            items = sorted(self._series.items())
        for labels, series in items:
            for bound, count in zip(self.buckets, series, strict=False):
                le = _labels(self.label_names, labels, f'le="{_number(bound)}"')
                yield f"{self.name}_bucket{le} {_number(count)}"
            inf = _labels(self.label_names, labels, 'le="+Inf"')
            yield f"{self.name}_bucket{inf} {_number(series[-2])}"
            plain = _labels(self.label_names, labels)
            yield f"{self.name}_count{plain} {_number(series[-2])}"
            yield f"{self.name}_sum{plain} {_number(series[-1])}"


class Counter:
    def __init__(self, name: str, help_text: str, label_names: Sequence[str] = ()) -> None:
        self.name, self.help, self.label_names = name, help_text, tuple(label_names)
        self._values: dict[tuple[str, ...], float] = {}
        self._lock = threading.Lock()

    def inc(self, *labels: str, amount: float = 1.0) -> None:
        with self._lock:
            self._values[labels] = self._values.get(labels, 0.0) + amount

    def value(self, *labels: str) -> float:
        with self._lock:
            return self._values.get(labels, 0.0)

    def render(self) -> Iterable[str]:
        yield f"# HELP {self.name} {self.help}"
        yield f"# TYPE {self.name} counter"
        with self._lock:
            items = sorted(self._values.items())
        for labels, value in items:
            yield f"{self.name}{_labels(self.label_names, labels)} {_number(value)}"


class Gauge:
    """A gauge read at scrape time from a callback returning {label values: value}."""

    def __init__(self, name: str, help_text: str, read: Callable[[], dict[tuple[str, ...], float]],
                 label_names: Sequence[str] = ()) -> None:
        self.name, self.help, self.read, self.label_names = name, help_text, read, tuple(label_names)

    def render(self) -> Iterable[str]:
        yield f"# HELP {self.name} {self.help}"
        yield f"# TYPE {self.name} gauge"
        for labels, value in sorted(self.read().items()):
            yield f"{self.name}{_labels(self.label_names, labels)} {_number(value)}"


class ServiceMetrics:
    """The service's metrics; gauges are bound to live state with `bind_gauges`."""

    def __init__(self) -> None:
        self.decisions = Counter("uav_search_decisions_total", "Decisions made, by algorithm.",
                                 ("algorithm",))
        self.decision_seconds = Histogram(
            "uav_search_decision_seconds",
            "Observation in to decision logged: queueing for a planning thread, belief update, "
            "planning and the log write.",
            LATENCY_BUCKETS_S, ("algorithm",))
        self.simulations = Histogram("uav_search_simulations_per_decision",
                                     "Planner simulations per decision.", SIMULATION_BUCKETS,
                                     ("algorithm",))
        self.rejected = Counter("uav_search_steps_rejected_total",
                                "Observations refused, by reason.", ("reason",))
        self.auth_failures = Counter("uav_search_auth_failures_total",
                                     "Requests refused for a missing or wrong token, by status.",
                                     ("status",))
        self.retries = Counter("uav_search_step_retries_total",
                               "Repeated seq answered from the log.")
        self.replay_mismatches = Counter(
            "uav_search_replay_mismatches_total",
            "Rebuilt decisions that differ from the logged ones (expected under time budgets).")
        self.gauges: list[Gauge] = []

    def bind_gauges(self, gauges: list[Gauge]) -> None:
        self.gauges = gauges

    def render(self) -> str:
        lines: list[str] = []
        for metric in (self.decisions, self.decision_seconds, self.simulations, self.rejected,
                       self.retries, self.replay_mismatches, self.auth_failures, *self.gauges):
            lines.extend(metric.render())
        return "\n".join(lines) + "\n"
