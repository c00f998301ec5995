"""``python -m flexarm.orchestration.cli``: the ``flexarm`` command."""
import sys

from flexarm.orchestration.cli.dispatch import main

sys.exit(main())
