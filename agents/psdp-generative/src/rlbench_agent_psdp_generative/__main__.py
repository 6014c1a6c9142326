"""`python -m rlbench_agent_psdp_generative`: the PSDP agent of the generative model."""

from rlbench.settings import parse_settings
from rlbench_agent_psdp_generative import psdp_generative

if __name__ == "__main__":
    psdp_generative.main(parse_settings(psdp_generative.Settings, description=psdp_generative.__doc__.splitlines()[0]))
