from toporig_cli.cli.app import main

main()
