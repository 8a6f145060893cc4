import sys

from symoden_bench.cli import main

sys.exit(main())
