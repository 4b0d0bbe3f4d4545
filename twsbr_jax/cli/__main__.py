"""`python -m twsbr_jax.cli ...` runs the `twsbr` command."""

import sys

from twsbr_jax.cli.main import main

sys.exit(main())
