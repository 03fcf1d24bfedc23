import sys

from topnav.cli import main

sys.exit(main())
