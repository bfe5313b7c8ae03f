r"""One module per ``magfit`` command, each with ``run(args) -> int``.

:func:`magfit.cli.main.main` imports only the module of the command it runs, so that a
command's dependencies are loaded only when it is used. Nothing is imported here.

Each ``run`` takes the parsed arguments of its command (an ``argparse.Namespace``) and
returns the exit code: 0 success, 1 the fit ran but failed, 2 bad usage or input (raised
as an :class:`~magfit.core.errors.InputError` and mapped by ``main``).
"""
