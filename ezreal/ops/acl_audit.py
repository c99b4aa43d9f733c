"""Make the router's access-control refusals visible in its log, without the per-message noise.

What eclipse-zenoh 1.10.2 logs (verified):
- a refused TLS handshake (no client certificate, unknown CA) is a WARN from `zenoh_link_tls`;
- a connection whose certificate matches no ACL subject is an INFO line at connect time;
- a message refused by the ACL is only a TRACE line of target
  `zenoh::net::routing::interceptor::access_control` ("<zid> on <subject> is unauthorized to Put
  (ingress) on <key>"), and the same target logs every *allowed* message at TRACE too.

So the router enables that target at TRACE and filters zenoh's log stream: allowed-message lines
are dropped, refusals become one rate-limited WARNING per (subject, action, key) with a count, and
every other line passes through. zenoh-python's log is written from Rust straight to file
descriptor 1 (stdout), hence the filter sits on the descriptor (a pipe read by a daemon thread), not
on Python's logging; filtered lines go to stderr beside Python's own log.
Set RUST_LOG to take over the zenoh filter entirely (the line filter still applies).
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time

ACL_TARGET = "zenoh::net::routing::interceptor::access_control"
DEFAULT_FILTER = f"warn,zenoh::net::routing::interceptor=info,{ACL_TARGET}=trace"
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_DECISION = re.compile(r"(?P<zid>[0-9a-f]+) on (?P<subject>\S+) is (?P<verdict>un)?authorized to "
                       r"(?P<action>.+?) on (?P<key>\S+)")
_CACHED = re.compile(r"Using cached result: (?P<zid>[0-9a-f]+) is (?P<verdict>un)?authorized to "
                     r"(?P<action>.+?) on (?P<key>\S+)")
_CACHING = re.compile(r"caching permissions for `(?P<key>[^`]*)`")
_UNMATCHED = re.compile(r"(?P<zid>[0-9a-f]+) did not match any configured ACL subject")
# Handshake failures are WARNs of the listener's accept task (thread acc-N).
_TLS_REFUSED = re.compile(r"WARN acc-\S+ .*zenoh_link_tls\S*: (?P<reason>.+?)(?:\. Hint: .*)?$")
_MAX_TRACKED = 10_000  # subjects/keys remembered for rate limiting; cleared beyond (long-running router)
# Found in review: the rate limit was per (subject, action, key), so one misbehaving (or hostile)
# certificate putting on ever new keys (ezreal/scout/x1, x2, ...) wrote one WARNING per message,
# unbounded. Each subject now gets at most this many DENIED lines per period; the rest are counted.
_PER_SUBJECT = 20
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_BATCH = 10  # decisions zenoh precomputes per flow when it caches a declared key expression
_installed = False


class DenialFilter:
    """Turns zenoh's ACL trace lines into rate-limited refusal warnings (pure: testable on strings).

    Two kinds of lines are refusals: "<zid> on <subject> is unauthorized to <action> on <key>" and,
    for a declared key expression (a publisher), "Using cached result: <zid> is unauthorized ...".
    When zenoh caches a declared key it first evaluates every action on it ("caching permissions
    for `key`" + ten decisions); those are not messages and are skipped.
    """

    def __init__(self, period_s: float = 5.0, clock=time.monotonic) -> None:
        self.period_s = period_s
        self._clock = clock
        self._last: dict[tuple[str, str, str], float] = {}
        self._suppressed: dict[tuple[str, str, str], int] = {}
        self._subjects: dict[str, str] = {}
        self._caching: dict[str, tuple[str, int]] = {}  # thread -> (key being cached, decisions left)
        self._budget: dict[str, tuple[float, int, int]] = {}  # subject -> (period start, lines, withheld)
        self.denials = 0

    def _remember(self, zid: str, subject: str) -> None:
        """Map a session id to its subject, bounded.

        Found in review: the "matches no ACL subject" branch added an entry per session without the
        size check of the decision branch, so a client reconnecting in a loop (new zid each time)
        grew the router's memory without limit."""
        if len(self._subjects) > _MAX_TRACKED:
            self._subjects.clear()
        self._subjects[zid] = subject

    def line(self, raw: str) -> str | None:
        """The line to write for one zenoh log line, or None to drop it."""
        if " is authorized to " in raw and not self._caching:
            return None  # the common case, one or two per routed message: skip the regexes
        text = (_ANSI.sub("", raw) if "\x1b" in raw else raw).rstrip("\n")
        if ACL_TARGET not in text:
            if m := _TLS_REFUSED.search(text):  # zenoh's hint there (open file limit) is misleading
                return f"{time.strftime('%H:%M:%S')} W ezreal.acl: TLS connection refused: {m['reason']}\n"
            return text + "\n"
        if m := _UNMATCHED.search(text):
            self._remember(m["zid"], f"{m['zid']} (certificate matching no ACL subject)")
            return (f"{time.strftime('%H:%M:%S')} W ezreal.acl: session {m['zid']} matches no ACL subject "
                    "(unknown certificate name): everything it sends is refused, mostly without a log line\n")
        thread = (_THREAD.search(text) or [None, ""])[1]
        if m := _CACHING.search(text):
            self._caching[thread] = (m["key"], _BATCH)
            return None
        if m := _DECISION.search(text):
            self._remember(m["zid"], _subject(m["subject"]))
            batch = self._caching.get(thread)
            if batch and batch[0] == m["key"]:
                if batch[1] > 1:
                    self._caching[thread] = (batch[0], batch[1] - 1)
                else:
                    del self._caching[thread]
                return None
            self._caching.pop(thread, None)
            return self._denied(m["zid"], m["action"], m["key"]) if m["verdict"] else None
        self._caching.pop(thread, None)
        if m := _CACHED.search(text):
            return self._denied(m["zid"], m["action"], m["key"]) if m["verdict"] else None
        return None if " TRACE " in text or " DEBUG " in text else text + "\n"

    def _denied(self, zid: str, action: str, key: str) -> str | None:
        self.denials += 1
        subject = self._subjects.get(zid, zid)
        k = (subject, action, key)
        now = self._clock()
        if len(self._last) > _MAX_TRACKED:
            self._last.clear()
            self._suppressed.clear()
        if len(self._budget) > _MAX_TRACKED:
            self._budget.clear()
        if now - self._last.get(k, -1e18) < self.period_s:
            self._suppressed[k] = self._suppressed.get(k, 0) + 1
            return None
        start, lines, withheld = self._budget.get(subject, (now, 0, 0))
        if now - start >= self.period_s:
            start, lines = now, 0
        if lines >= _PER_SUBJECT:
            self._budget[subject] = (start, lines, withheld + 1)
            if withheld == 0:
                return (f"{time.strftime('%H:%M:%S')} W ezreal.acl: {subject}: over {_PER_SUBJECT} refused keys in "
                        f"{self.period_s:g} s; further refusals are counted, not logged\n")
            return None
        self._budget[subject] = (start, lines + 1, 0)
        n = self._suppressed.pop(k, 0)
        self._last[k] = now
        more = f" (+{n} more since last report)" if n else ""
        if withheld:
            more += f" (+{withheld} refusals on other keys not logged)"
        return f"{time.strftime('%H:%M:%S')} W ezreal.acl: DENIED {action} on {key} from {subject}{more}\n"


def _subject(raw: str) -> str:
    """'Interface(eth0)+CertCommonName(perception)+Transport(Tls)+<zid>' -> 'cn=perception if=eth0 tls'."""
    parts = {}
    for item in raw.split("+"):
        if "(" in item and item.endswith(")"):
            name, value = item[:-1].split("(", 1)
            parts[name] = value
    out = []
    if "CertCommonName" in parts:
        out.append(f"cn={parts['CertCommonName']}")
    if "Username" in parts:
        out.append(f"user={parts['Username']}")
    if "Interface" in parts:
        out.append(f"if={parts['Interface']}")
    if "Transport" in parts:
        out.append(parts["Transport"].lower())
    return " ".join(out) or raw


def install(period_s: float = 5.0) -> bool:
    """Start zenoh logging through the denial filter; call once, before any session opens.
    Returns False (and changes nothing) when already installed or stdout cannot be redirected.

    zenoh-python's tracing subscriber writes to stdout (fd 1); the filtered lines go to stderr with
    Python's own log, so one stream holds the whole router log. Python's print() keeps the real stdout.
    """
    global _installed
    if _installed:
        return False
    import zenoh

    try:
        real_stdout = os.dup(1)
        r, w = os.pipe()
        os.dup2(w, 1)
        os.close(w)
    except OSError:
        return False
    sys.stdout = os.fdopen(real_stdout, "w", buffering=1, errors="replace")
    filt = DenialFilter(period_s)

    def pump() -> None:
        with os.fdopen(r, "r", errors="replace") as pipe:
            for raw in pipe:
                try:
                    line = filt.line(raw)
                    if line is not None:
                        sys.stderr.write(line)
                        sys.stderr.flush()
                except Exception:  # the pump must outlive any odd line, or zenoh blocks on a full pipe
                    continue

    threading.Thread(target=pump, name="zenoh-log-filter", daemon=True).start()
    os.environ.setdefault("NO_COLOR", "1")  # plain text through the pipe (tracing honours NO_COLOR)
    zenoh.init_log_from_env_or(DEFAULT_FILTER)
    _installed = True
    return True
