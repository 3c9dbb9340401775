<?xml version="1.0"?>
<!-- Lets Drake's PackageMap resolve package://ccb/... to this models/ folder. -->
<package format="2">
  <name>ccb</name>
  <version>0.1.0</version>
  <description>Model files of the causal control basis (ccb): furniture and scene SDFormat.</description>
  <maintainer email="ccb@example.com">ccb developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
