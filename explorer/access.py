"""Who may open the explorer: a per-launch token, and Host and Origin checks, on every HTTP request.

The explorer shows patient images, and any web page open in the same browser can reach a server
on 127.0.0.1. So, as notebook servers do, every request (the page and the websocket) must carry
the launch token, in the URL (``?token=``) or in the cookie the page sets when opened with it;
its ``Host`` must name this machine (a DNS-rebinding page sends its own domain); and a websocket's
``Origin``, when the browser sends one, must be the page's own origin (a foreign page's websocket
carries the foreign origin). Plain functions over plain strings: viser is wired in ``server``.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import re
import secrets
from dataclasses import dataclass, field
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

from colonslam.errors import ConfigError

TOKEN_ENV = "COLONSLAM_EXPLORER_TOKEN"
TOKEN_PATTERN = re.compile(r"[A-Za-z0-9._~-]{12,256}")
LOCAL_NAMES = ("localhost",)
WILDCARD_HOSTS = ("0.0.0.0", "::", "")
# Sent with every page: no framing by other sites, no token in a Referer, nothing cached.
SECURITY_HEADERS = {
    "Content-Security-Policy": "frame-ancestors 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


def new_token() -> str:
    return secrets.token_urlsafe(24)


def choose_token(given: str | None, environ: dict[str, str] | None = None) -> str:
    """``--token``, else the environment variable, else a fresh random one."""
    environ = os.environ if environ is None else environ
    token, source = (given, "--token") if given is not None else (environ.get(TOKEN_ENV), TOKEN_ENV)
    if token is None:
        return new_token()
    if not TOKEN_PATTERN.fullmatch(token):
        raise ConfigError(None, f"{source} must be 12-256 characters from A-Z a-z 0-9 . _ ~ - "
                                f"(it goes into a URL), got {len(token)} characters")
    return token


def is_loopback(host: str) -> bool:
    if host.lower() in LOCAL_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def is_wildcard(host: str) -> bool:
    return host in WILDCARD_HOSTS


def url_host(host: str) -> str:
    """The host part of a URL to this server: wildcards become the loopback they also serve."""
    if host == "::":
        return "[::1]"  # asyncio binds '::' IPv6-only: 127.0.0.1 would not answer
    if is_wildcard(host):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def server_url(host: str, port: int, token: str) -> str:
    return f"http://{url_host(host)}:{port}/?token={token}"


def cookie_name(port: int) -> str:
    # cookies are shared by every port of a host: one name per port keeps two explorers apart
    return f"colonslam-explorer-{port}"


@dataclass(frozen=True)
class Verdict:
    allowed: bool
    reason: str = ""
    set_cookie: str | None = None  # a header value, when the request proved the token in its URL


@dataclass(frozen=True)
class AccessPolicy:
    """What a request must show. ``bind_host`` is what the server listens on; ``extra_hosts``
    are further names users may type (a reverse proxy's, a machine alias)."""

    token: str
    bind_host: str = "127.0.0.1"
    extra_hosts: tuple[str, ...] = ()
    machine_names: tuple[str, ...] = field(default_factory=tuple)

    def host_allowed(self, hostname: str) -> bool:
        """Loopback always; the bind address; on a network bind, any IP literal (a rebinding page
        always uses a domain name) and this machine's names; plus the names given."""
        name = hostname.lower().strip("[]").rstrip(".")
        if not name:
            return False
        if is_loopback(name) or name == self.bind_host.lower().strip("[]"):
            return True
        if name in (h.lower() for h in self.extra_hosts):
            return True
        if is_loopback(self.bind_host):
            return False
        try:
            ipaddress.ip_address(name)
            return True
        except ValueError:
            return name in (h.lower() for h in self.machine_names)

    def check(self, path: str, headers: dict[str, str], port: int) -> Verdict:
        """May this request (page, file or websocket handshake) be served?"""
        host = headers.get("host")
        if host is None:
            return Verdict(False, "no Host header")
        parsed = _split_host(host)
        if parsed is None or not self.host_allowed(parsed[0]):
            return Verdict(False, f"Host {host!r} is not this machine")
        origin = headers.get("origin")
        if origin is not None and not _same_origin(origin, parsed, port):
            return Verdict(False, f"Origin {origin!r} is not this page")
        in_url = _query_token(path)
        in_cookie = _cookie_token(headers.get("cookie"), cookie_name(port))
        if in_url is not None and _equal(in_url, self.token):
            cookie = f"{cookie_name(port)}={self.token}; HttpOnly; SameSite=Strict; Path=/"
            return Verdict(True, set_cookie=cookie)
        if in_cookie is not None and _equal(in_cookie, self.token):
            return Verdict(True)
        return Verdict(False, "wrong token" if (in_url or in_cookie) else "no token")


def _equal(a: str, b: str) -> bool:
    return hmac.compare_digest(a.encode("utf-8", "replace"), b.encode("utf-8", "replace"))


def _split_host(value: str) -> tuple[str, int | None] | None:
    """('name', port or None) from a Host header; None when it is not one."""
    value = value.strip()
    match = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[^:\[\]/@\s]+)(?::(\d{1,5}))?", value)
    if match is None:
        return None
    return match.group(1).strip("[]"), int(match.group(2)) if match.group(2) else None


def _same_origin(origin: str, host: tuple[str, int | None], port: int) -> bool:
    """The Origin names the host the request was sent to, on this server's port, over http(s)."""
    try:
        parts = urlsplit(origin)
        origin_port = parts.port
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return False
    origin_port = origin_port or (443 if parts.scheme == "https" else 80)
    host_port = host[1] or 80
    return parts.hostname.lower() == host[0].lower() and origin_port == host_port == port


def _query_token(path: str) -> str | None:
    query = urlsplit(path).query
    values = parse_qs(query, keep_blank_values=True).get("token")
    return values[-1] if values else None


def _cookie_token(header: str | None, name: str) -> str | None:
    if not header:
        return None
    cookie = SimpleCookie()
    try:
        cookie.load(header)
    except CookieError:
        return None
    morsel = cookie.get(name)
    return morsel.value if morsel is not None else None


def refusal_text(verdict: Verdict) -> str:
    return (f"ColonSLAM explorer: access refused ({verdict.reason}). Open the URL that "
            f"'colonslam explore' printed, with its ?token=.\n")
