from mhtrack.cli import main

raise SystemExit(main())
