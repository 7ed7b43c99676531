import sys

from magman.cli.main import main

sys.exit(main())
