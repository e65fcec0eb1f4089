from .eval import main

raise SystemExit(main())
