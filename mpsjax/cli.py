"""``mpsjax run CONFIG.yaml --out DIR [--set key=value ...] [--quiet]``, ``mpsjax run --resume DIR``,
``mpsjax check CONFIG.yaml``, ``mpsjax scenes``, ``mpsjax calibrate``, ``mpsjax sweep``.

Exit status: 0 completed, 1 diverged or failed, or an output file could not be written, 2 bad
config or command line (one-line message, no traceback), 143 / 130 stopped by SIGTERM / SIGINT
(a checkpoint was written first: resume with ``mpsjax run --resume DIR``)."""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import warnings

from .api import INTERRUPTED_EXIT, run
from .config import ConfigError, estimate, load_config
from .driver import compiling
from .errors import OutputError
from .scenes import SCENES


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        print(f"mpsjax: error: {message}", file=sys.stderr)
        sys.exit(2)


def _parser():
    p = _Parser(prog="mpsjax", description="MPS free-surface flow simulator (JAX)")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene (or --resume DIR to continue a checkpointed run)")
    r.add_argument("config", nargs="?")
    r.add_argument("--out", help="output directory")
    r.add_argument("--resume", metavar="DIR", help="continue the newest checkpoint in DIR")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    c = sub.add_parser("check", help="validate a config without running it")
    c.add_argument("config")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    sub.add_parser("scenes", help="list the scenes")
    # commands that live in their own modules: each module has add_arguments(parser) and
    # cli_main(args) -> exit status (ConfigError is turned into exit 2 here)
    for name, module, helptext in _MODULE_COMMANDS:
        sp = sub.add_parser(name, help=helptext)
        _command_module(module).add_arguments(sp)
    return p


_MODULE_COMMANDS = (
    ("calibrate", "calibration", "fit parameters to a reference by gradient (optax)"),
    ("sweep", "sweep", "run a grid of parameter values as one vmapped batch"),
)


def _command_module(name):
    return importlib.import_module(f"mpsjax.{name}")


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings (SizeWarning: a very long run, very many files; FutureWarning: an old key) as
    one line."""
    print(f"mpsjax: warning: {message}", file=sys.stderr if file is None else file)


def main(argv=None):
    """The command line (``argv`` None: ``sys.argv``); returns the exit status.  ``mpsjax run``
    typed on the command line leaves with ``os._exit`` once its outputs are closed: the
    interpreter's teardown (freeing the jax runtime, every module and array) took 0.4-1 s
    (docs/performance.md) and writes nothing.  So does any command that a signal stopped
    during a compile, which XLA cannot cancel (the interpreter must not finalise under it)."""
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        code = _main(argv)
    if compiling() or (argv is None and sys.argv[1:2] == ["run"]):
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


def _main(argv):
    args = _parser().parse_args(argv)
    if args.command == "scenes":
        for name, s in SCENES.items():
            print(f"{name:20s} {s.dim}D  {s.summary}")
        return 0
    for name, module, _ in _MODULE_COMMANDS:
        if args.command == name:
            try:
                return _command_module(module).cli_main(args)
            except ConfigError as e:
                print(f"mpsjax: error: {e}", file=sys.stderr)
                return 2
    if args.command == "run":
        if args.resume:
            if args.config or args.set:
                return _usage("run --resume DIR continues with the config saved in DIR; "
                              "give no config or --set")
            if args.out and args.out != args.resume:
                return _usage("run --resume DIR writes into DIR; drop --out")
        elif not args.config:
            return _usage("run: give a config file (or --resume DIR)")
        elif not args.out:
            return _usage("run: --out DIR is required")
    try:
        if args.command == "check":
            cfg = load_config(args.config, args.set)     # validates everything; compiles nothing
            print(f"{args.config}: ok (scene {cfg['scene']}, scheme {cfg['scheme']})")
            print(f"resources: {estimate(cfg).describe()}")
            return 0
        if args.resume:
            s = run(None, args.resume, resume=True, progress=False if args.quiet else None,
                    handle_signals=True)
        else:
            cfg = load_config(args.config, args.set)
            s = run(cfg, args.out, progress=False if args.quiet else None, handle_signals=True,
                    inputs=(args.config,))
    except ConfigError as e:
        print(f"mpsjax: error: {e}", file=sys.stderr)
        return 2
    except OutputError as e:          # a snapshot or plot that could not be written
        print(f"mpsjax: error: {e}", file=sys.stderr)
        return 1
    msg = f"{s['status']}: t = {s['t_reached']:.6g} s, {s['steps']} steps, " \
          f"{s['wall_time_s']:.2f} s wall (+{s['compile_time_s']:.2f} s compile)"
    if s["reason"]:
        msg += f"; {s['reason']}"
    print(msg)
    if s["status"] == "interrupted":
        return INTERRUPTED_EXIT.get(s["signal"], 3)
    return 0 if s["status"] == "completed" else 1


def _usage(message):
    print(f"mpsjax: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
