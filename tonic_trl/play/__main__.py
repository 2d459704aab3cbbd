import sys

from tonic_trl.play.command import main

sys.exit(main())
