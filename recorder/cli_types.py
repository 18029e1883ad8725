"""Option types the commands share: a finite number in a range, an IPv4 address, a port."""

from __future__ import annotations

import ipaddress
import math

import click


class Number(click.ParamType):
    """A finite number in a range: `nan`, `inf` and `1e400` are refused in one line naming the option
    (click's FLOAT accepts them, and a NaN --min-free silently disabled the low-disk stop)."""

    name = "number"

    def __init__(self, low: float, *, low_open: bool = False, high: float | None = None, high_open: bool = False,
                 unit: str = "") -> None:
        self.low, self.low_open, self.high, self.high_open, self.unit = low, low_open, high, high_open, unit

    def convert(self, value, param, ctx):  # noqa: ANN001, ANN201 - click's signature
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            number = float(value)
        else:
            try:
                number = float(str(value).strip())
            except ValueError:
                self.fail(f"expected a number{self.unit}, got {value!r}", param, ctx)
        if not math.isfinite(number):
            self.fail(f"expected a finite number{self.unit}, got {value!r}", param, ctx)
        if number < self.low or (self.low_open and number == self.low):
            bound = f"greater than {self.low:g}" if self.low_open else f"at least {self.low:g}"
            self.fail(f"must be {bound}{self.unit}, got {value!r}", param, ctx)
        if self.high is not None and (number > self.high or (self.high_open and number == self.high)):
            bound = f"less than {self.high:g}" if self.high_open else f"at most {self.high:g}"
            self.fail(f"must be {bound}{self.unit}, got {value!r}", param, ctx)
        return number


class Address(click.ParamType):
    """An IPv4 address (what the UDP sockets and the sensor filter take)."""

    name = "address"

    def convert(self, value, param, ctx):  # noqa: ANN001, ANN201 - click's signature
        try:
            return str(ipaddress.IPv4Address(str(value).strip()))
        except ValueError:
            self.fail(f"expected an IPv4 address such as 192.168.1.201, got {value!r}", param, ctx)


SECONDS = Number(0, low_open=True, unit=" of seconds")
PORT = click.IntRange(1, 65535)
