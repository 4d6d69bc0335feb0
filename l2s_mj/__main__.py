import sys

from l2s_mj.cli import main

sys.exit(main())
