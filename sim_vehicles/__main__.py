import sys

from sim_vehicles.cli import main

sys.exit(main())
