"""``python -m langqd.cli ...`` runs the command line (as ``python -m langqd``)."""

from langqd.cli._main import main

__all__: list[str] = []

raise SystemExit(main())
