r"""``magfit live``: calibrate while the board turns (docs/live.md).

The command opens the source, starts the browser view (unless ``--no-browser``; then
the terminal status line), runs :func:`magfit.live.session.run_session` and writes the
final calibration to ``-o`` when it succeeded. Exit code 0 when the final fit succeeded
(also after Ctrl-C, which ends a session normally), 1 when it failed; a failed fit never
writes ``-o``.
"""

from __future__ import annotations

import argparse
import math
import sys

from magfit.cli.commands.fit import finish
from magfit.cli.common import options
from magfit.cli.exitcodes import EXIT_OK
from magfit.core.errors import InputError
from magfit.core.files import check_not_input, message_text, protect_inputs
from magfit.live.engine import LiveEngine
from magfit.live.formats import LineDecoder
from magfit.live.server import serve
from magfit.live.session import run_session
from magfit.live.sources import list_ports, open_source
from magfit.live.terminal import StatusLine

__all__ = ["run"]


def _list_ports() -> int:
    ports = list_ports()
    for device, description in ports:
        print(f"{message_text(device, 200)}\t{message_text(description, 200)}")
    if not ports:
        print("magfit: no serial ports found", file=sys.stderr)
    return EXIT_OK


def _notice(status: StatusLine, text: str) -> None:
    status.close()  # a line of its own, not inside the status line
    print(f"magfit: {text}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    r"""Run one live session; write ``-o``; print the summary (or ``--json``)."""
    if args.list_ports:
        return _list_ports()
    if args.data is None:
        raise InputError(
            "give a SOURCE: a serial port, '-' (stdin), udp://[host]:port, tcp://host:port "
            "or a file (magfit live --list-ports lists the serial ports)"
        )
    if args.record:
        check_not_input(args.record)
        if args.output:
            with protect_inputs([args.record]):
                check_not_input(args.output)
    source = open_source(args.data, baud=args.baud, follow=args.follow)
    decoder = LineDecoder(args.format, args.columns)
    engine = LiveEngine(
        unit=args.unit,
        field=args.field_strength,
        target_deg=args.target_deg,
        writer=source,
        method=args.method,
        options=options(args.option),
        inclination=None if args.inclination is None else math.radians(args.inclination),
        align=args.align,
    )
    view = None
    status = StatusLine(tty=False if not args.no_browser else None)
    if not args.no_browser:
        view = serve(engine, host=args.host, port=args.port, open_browser=True)
        print(f"magfit: live view at {view.url} (Ctrl-C ends)", file=sys.stderr, flush=True)
    try:
        result = run_session(
            source,
            engine,
            decoder,
            record=args.record,
            until=args.until,
            duration=args.duration,
            status=status if status.tty else None,
            notice=lambda text: _notice(status, text),
        )
    finally:
        status.close()
        if view is not None:
            view.stop()
    cal = result.calibration
    print(
        f"magfit: {result.reason}: {result.n_accepted} samples accepted, "
        f"{result.n_skipped} lines skipped (format {result.format or 'not detected'})",
        file=sys.stderr,
    )
    if result.source_error:
        print(f"magfit: the source failed: {message_text(result.source_error)}", file=sys.stderr)
    if args.record:
        print(f"wrote {message_text(args.record)} ({result.n_recorded} samples)", file=sys.stderr)
    code = finish(cal, result.quality, args.output, quiet=args.json)
    if args.json:
        sys.stdout.write(cal.to_json())
    return code
