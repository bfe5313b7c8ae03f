from magfit.cli.main import main

raise SystemExit(main())
