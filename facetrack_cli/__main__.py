from facetrack_cli.cli.main import main

main()
