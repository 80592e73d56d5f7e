"""Typed errors of the dryve D1 driver.

Every error is a :class:`DryveError` (itself a :class:`bonnbot_opt.errors.BonnbotError`). The
communication errors also derive from the matching built-in (``TimeoutError``, ``ConnectionError``)
so that generic ``except OSError`` handlers still see them.

===========================  =========================================================================
error                        raised when
===========================  =========================================================================
DryveConnectionError         the TCP connection cannot be opened, or is lost and the retry failed
DryveTimeoutError            no (complete) answer within the transport's ``timeout_s``
MotionTimeoutError           a motion (move, homing, state change) did not finish in its time budget
ProtocolError                an answer is malformed or does not match its request (transaction id,
                             object, read/write, size)
GatewayExceptionError        the gateway answered with a Modbus exception (function | 0x80, ``code``)
DriveFaultError              the drive reports a fault (statusword bit 3); ``error_code`` is 603Fh
FollowingError               a fault caused by a following error (statusword bit 13, or 8611h)
HomingError                  homing ended with the homing-error bit (statusword bit 13 in mode 6)
NotEnabledError              motion asked for while the drive is not in *operation enabled*, or the
                             DI7 remote input (statusword bit 9) reads 0
NotHomedError                motion asked for before the axis was homed (2014h bit 0)
ConfigurationError           the drive's units or limits disagree with the driver's configuration
===========================  =========================================================================
"""

from __future__ import annotations

from bonnbot_opt.errors import BonnbotError

#: Modbus exception codes (Modbus application protocol v1.1b3, section 7).
EXCEPTION_NAMES: dict[int, str] = {
    0x01: "illegal function",
    0x02: "illegal data address",
    0x03: "illegal data value",
    0x04: "server device failure",
    0x05: "acknowledge",
    0x06: "server device busy",
    0x08: "memory parity error",
    0x0A: "gateway path unavailable",
    0x0B: "gateway target device failed to respond",
}


class DryveError(BonnbotError):
    """Base class of every error raised by :mod:`bonnbot_opt.hardware.dryve`."""


class DryveConnectionError(DryveError, ConnectionError):
    """The TCP connection to the gateway could not be opened or was lost."""


class DryveTimeoutError(DryveError, TimeoutError):
    """No complete answer arrived within the timeout."""


class MotionTimeoutError(DryveTimeoutError):
    """A motion or state change did not complete within its time budget."""


class ProtocolError(DryveError):
    """A malformed answer, or one that does not match the request it should answer."""


class GatewayExceptionError(DryveError):
    """The gateway answered with a Modbus exception response.

    ``code`` is the Modbus exception code (1 illegal function, 2 illegal data address,
    3 illegal data value, 4 server device failure, ...); ``function`` the function code echoed
    without the 0x80 flag; ``index``/``subindex`` the object the request addressed (if known).
    """

    def __init__(
        self, code: int, *, function: int = 0x2B, index: int | None = None, subindex: int | None = None
    ) -> None:
        self.code = code
        self.function = function
        self.index = index
        self.subindex = subindex
        where = f" for object {index:04X}h sub {subindex}" if index is not None else ""
        name = EXCEPTION_NAMES.get(code, "unknown exception")
        super().__init__(f"gateway exception {code:#04x} ({name}){where}")


class DriveFaultError(DryveError):
    """The drive is in fault (statusword bit 3). ``error_code`` is object 603Fh (or ``None``)."""

    def __init__(self, message: str, *, statusword: int | None = None, error_code: int | None = None) -> None:
        self.statusword = statusword
        self.error_code = error_code
        extra = []
        if statusword is not None:
            extra.append(f"statusword {statusword:#06x}")
        if error_code is not None:
            extra.append(f"error code {error_code:04X}h")
        super().__init__(f"{message} ({', '.join(extra)})" if extra else message)


class FollowingError(DriveFaultError):
    """The drive faulted because the actual position left the following-error window (6065h)."""


class HomingError(DryveError):
    """Homing failed (statusword bit 13 in homing mode) or did not set 2014h bit 0."""


class NotEnabledError(DryveError):
    """Motion was asked for while the drive is not in *operation enabled* or DI7 (remote) is 0."""


class NotHomedError(DryveError):
    """Motion was asked for before the axis was homed."""


class ConfigurationError(DryveError):
    """The drive's configuration (units, feed constant, limits) disagrees with the driver's."""
