"""``python -m rqcli.cli``: the ``rq`` command line."""

from rqcli.cli.app import main  # importing rqcli.cli.app runs rqcli/cli/__init__: the commands

main()
