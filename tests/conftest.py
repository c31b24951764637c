"""Test-session set-up shared by every test file."""

from __future__ import annotations

import signal

# A shell starts a background job (`make test &`, nohup, a job runner without job control)
# with SIGINT ignored, and an ignored signal stays ignored across exec: every handctl the
# tests start would then ignore Ctrl-C, and the tests of what Ctrl-C does fail for a reason
# that is not handctl's. Caught (not ignored) here, it reaches each child as the default.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
