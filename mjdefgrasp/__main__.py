import sys

from mjdefgrasp.cli.main import main

sys.exit(main())
