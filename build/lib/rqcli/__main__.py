"""``python -m rqcli`` runs the ``rq`` command line."""

from rqcli.cli import main

main()
