from mhtrack.apps.cli import main

raise SystemExit(main())
