"""The client's exceptions: every refusal of the service, with the problem's ``detail``."""

from __future__ import annotations

from typing import Any


class TTTError(Exception):
    """A request the service refused (or that never reached it).

    The service answers every error as RFC 9457 ``application/problem+json``; its fields are
    kept here. ``status`` is ``None`` when no answer came back (the server is unreachable, or
    closed the connection while a file was being sent).

    Attributes:
        status: The HTTP status (401, 404, 409, 422, …), or ``None``.
        detail: The problem's ``detail`` (or the start of a body that was not a problem).
        method: The request's method.
        url: The request's URL.
        field: For a 422, the JSON path of the invalid field (``cosmology.omega_m``).
        problem: The whole problem document, when there was one.
    """

    def __init__(
        self,
        status: int | None,
        detail: str,
        *,
        method: str = "",
        url: str = "",
        field: str | None = None,
        problem: dict[str, Any] | None = None,
        reason: str = "",
    ) -> None:
        self.status = status
        self.detail = detail
        self.method = method
        self.url = url
        self.field = field
        self.problem = problem or {}
        self.reason = reason
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f"{self.method} {self.url}: " if self.method else ""
        if self.status is None:
            return f"{where}{self.detail}"
        reason = f" {self.reason}" if self.reason else ""
        detail = self.detail
        if self.field and self.field not in detail:
            detail = f"{detail} (field {self.field})"
        hint = " — check the token (TTT_TOKEN)" if self.status == 401 else ""
        return f"{where}HTTP {self.status}{reason}: {detail}{hint}"


class JobFailed(TTTError):
    """A job that ended ``failed`` or ``cancelled``, raised by :meth:`Client.wait`.

    ``detail`` (and ``error``) is the job's ``error``; ``job`` the job as last read.
    """

    def __init__(self, job: dict[str, Any]) -> None:
        self.job = job
        self.error: str = job.get("error") or "no error recorded"
        super().__init__(None, self.error)

    def __str__(self) -> str:
        return f"job {self.job.get('id')} {self.job.get('status')}: {self.error}"


class RegistrationFailed(TTTError):
    """Files registered in place that the server's check refused, raised by
    :meth:`Client.register`; ``snapshot`` is the snapshot as last read."""

    def __init__(self, snapshot: dict[str, Any]) -> None:
        self.snapshot = snapshot
        registration = snapshot.get("registration") or {}
        error = registration.get("error") or "no error recorded"
        super().__init__(None, error)

    def __str__(self) -> str:
        return f"{self.snapshot.get('label')}: the server refused the files: {self.detail}"
