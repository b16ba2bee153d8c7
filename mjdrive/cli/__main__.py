from mjdrive.cli.main import main

raise SystemExit(main())
