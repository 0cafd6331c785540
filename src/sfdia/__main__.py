import sys

from sfdia.cli import main

sys.exit(main())
