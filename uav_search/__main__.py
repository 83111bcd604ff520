from uav_search.cli import main

raise SystemExit(main())
