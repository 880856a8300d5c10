from spoc_fleet.cli import main

main()
