"""`python -m hpcjax` is the `hpcjax` command."""
import sys

from hpcjax.cli import main

sys.exit(main())
