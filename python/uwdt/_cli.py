"""The `uwdt` command that `pip install .` installs: the same program as `cargo run --release
--`, run in this process by the native module (`uwdt._uwdt.cli_main`)."""
from __future__ import annotations

import os
import signal
import sys
from typing import Sequence


def run(argv: Sequence[str]) -> int:
    """The `uwdt` program with these arguments, in this process; its exit status."""
    # set before the native code starts its threads (the binary sets it itself)
    os.environ.setdefault("CANDLE_BARRIER_POOL_SPIN_LIMIT", "200")
    from . import _uwdt

    return _uwdt.cli_main(["uwdt", *argv])


def main() -> None:
    # Ctrl-C ends the command as it ends the binary (every stage is resumable); Python's own
    # handler would wait for the native call to return
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    sys.stdout.flush()
    sys.exit(run(sys.argv[1:]))


if __name__ == "__main__":
    main()
