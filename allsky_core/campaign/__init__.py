"""Real campaigns: a campaign file (``scenes/campaigns/*.toml``) -> an observation directory.

* :mod:`~allsky_core.campaign.schema`: the campaign file, validated (:func:`load_campaign`);
* :mod:`~allsky_core.campaign.frames`: finding, timing and grouping the images, pairing stations;
* :mod:`~allsky_core.campaign.brackets`: exposure-bracket fusion (Mertens, Debevec);
* :mod:`~allsky_core.campaign.ingest`: writing ``<station>/observation.json`` for every station,
  all or none (:func:`ingest_campaign`).

Formats: ``docs/formats.md`` ("Campaign file", "observation.json").
"""

from allsky_core.campaign.schema import Campaign, CampaignError, load_campaign

__all__ = ["Campaign", "CampaignError", "load_campaign"]
