r"""One module per ``magfit`` command, each with ``run(args) -> int``.

:func:`magfit.cli.main.main` imports only the module of the command it runs, so that a
command's dependencies are loaded only when it is used. Nothing is imported here.
"""
