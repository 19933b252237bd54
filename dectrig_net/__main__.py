from dectrig_net.cli import main

main()
