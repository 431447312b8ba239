import sys

from d2caf.cli import main

sys.exit(main())
