from omr_codegen.cli import main

raise SystemExit(main())
