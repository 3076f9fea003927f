"""`python -m generator.cli ...` (what the add-on and the benches spawn)."""

import sys

from generator.cli.app import main

sys.exit(main())
