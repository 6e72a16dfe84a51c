"""Who may use the server: loopback by default, a token for any other host, CSRF on every POST.

* **Loopback** (the default ``--host 127.0.0.1``): only this machine can
  connect, and the ``Host`` header must name it (so a web page elsewhere
  cannot reach the server by DNS rebinding). No token is asked.
* **Any other host**: every request must carry the server's token. The URL
  the server prints has ``?token=…``; the first page load turns it into an
  HttpOnly, SameSite=Strict cookie and redirects to the URL without it (so
  it does not stay in the address bar or the history). Scripts may send
  ``Authorization: Bearer …`` instead. Anything else gets 401.
* **CSRF**: every state-changing request is a POST carrying a CSRF token, an
  HMAC of the server's secret and the session (``csrf`` form field or
  ``X-CSRF-Token`` header). The token is in the page, which another site
  cannot read. The secret is kept in the folder (``DIR/.secret``), so a
  restarted server keeps the open pages working.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from biteask.paths import write_durably

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
TOKEN_COOKIE = "biteask_token"
CSRF_HEADER = "x-csrf-token"
#: The CSRF scope of the JSON API's requests that are about no one session.
API_SCOPE = "api"


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` lets only this machine connect.

    >>> is_loopback("127.0.0.1"), is_loopback("0.0.0.0"), is_loopback("::1")
    (True, False, True)
    """
    return host in LOOPBACK_HOSTS or host.startswith("127.")


def _secret_file(path: Path, size: int) -> str:
    """The secret kept in ``path`` (made, readable by its owner only, when missing)."""
    if path.is_file():
        return path.read_text(encoding="ascii").strip()
    value = secrets.token_urlsafe(size)
    write_durably(path, value.encode("ascii"))
    os.chmod(path, 0o600)
    return value


@dataclass(frozen=True)
class Access:
    """The server's token (None on loopback) and CSRF secret."""

    token: str | None
    secret: bytes

    @classmethod
    def for_folder(cls, folder: Path, host: str, token: str | None = None) -> Access:
        """The access rules of a server on ``host`` whose sessions are in ``folder``."""
        secret = _secret_file(folder / ".secret", 32).encode("ascii")
        if is_loopback(host):
            return cls(None, secret)
        return cls(token or _secret_file(folder / ".token", 24), secret)

    def csrf(self, scope: str) -> str:
        """The CSRF token of ``scope`` (a session id, or :data:`API_SCOPE`)."""
        return hmac.new(self.secret, scope.encode("utf-8"), hashlib.sha256).hexdigest()[:32]

    def csrf_ok(self, scope: str, given: str | None) -> bool:
        """Whether ``given`` is the CSRF token of ``scope`` (compared in constant time)."""
        return given is not None and hmac.compare_digest(self.csrf(scope), given)

    def token_ok(self, given: str | None) -> bool:
        """Whether ``given`` is the server's token (always, on loopback)."""
        if self.token is None:
            return True
        return given is not None and hmac.compare_digest(self.token, given)
