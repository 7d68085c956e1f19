from spfinger.cli import main

raise SystemExit(main())
