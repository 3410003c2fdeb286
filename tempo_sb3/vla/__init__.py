"""The three parts of a VLAPolicy (eq. 2): the frozen vision-language backbone, the semantic projection and the action expert."""
