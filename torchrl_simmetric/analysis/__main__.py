from torchrl_simmetric.analysis.report import main

main()
