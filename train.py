"""
Train with the RL Zoo: ``python train.py --algo quadq --env RampMerge-v1`` (every rl-zoo3 flag works).

``--algo X`` reads ``zoo_configs/X.yml`` unless ``--conf-file`` is given; one torch thread unless ``--num-threads``.
"""

from sb3_quadq.zoo import main

if __name__ == "__main__":
    main()
