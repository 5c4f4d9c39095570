from jaxpole.cli import main

raise SystemExit(main())
