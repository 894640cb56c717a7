import sys

from vrgps_camera.node import main

sys.exit(main())
