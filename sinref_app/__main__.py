import sys

from sinref_app.cli.main import main

sys.exit(main())
