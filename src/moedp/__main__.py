import sys

from moedp.cli import main

sys.exit(main())
