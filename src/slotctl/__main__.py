from slotctl.cli import main

main()
