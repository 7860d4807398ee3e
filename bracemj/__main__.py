"""``python -m bracemj`` is the ``bracemj`` command."""

from bracemj.cli import main

raise SystemExit(main())
