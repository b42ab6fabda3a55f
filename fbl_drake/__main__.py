import sys

from fbl_drake.cli import main

sys.exit(main())
