"""A request refused: one line and a code — the API's and the control process's replies."""

from __future__ import annotations

from plc_ctrl.reader import one_line

CODES = ("bad_request", "busy", "state", "refused", "internal")


class ApiError(Exception):
    """A request refused: one line, and a code (``bad_request``, ``busy``, ``state``, ``refused``)."""

    def __init__(self, message: str, code: str = "bad_request"):
        super().__init__(one_line(message))
        self.code = code


def refusal(e: ApiError) -> dict:
    return {"ok": False, "code": e.code, "error": str(e)}
