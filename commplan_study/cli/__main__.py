"""`python -m commplan_study.cli`: the same as the `commplan-study` command."""

import sys

from commplan_study.cli import main

sys.exit(main())
