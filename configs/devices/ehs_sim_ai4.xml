<?xml version="1.0" encoding="utf-8"?>
<!-- ESI (EtherCAT Slave Information, ETG.2000) of the simulated 4-channel analog input terminal
     of ehs-bench's EtherCAT segment (sim_target/ethercat): the LVDT (piston position), the
     chamber pressures A and B and the supply pressure, each a signed 32-bit raw value.
     Vendor id 0x00EB5000 is FICTITIOUS (not assigned by the ETG); no real device has it.
     No mailbox: the process data is fixed (Fixed="1"), on SM0 at 0x1100. -->
<EtherCATInfo Version="1.6">
  <Vendor>
    <Id>#x00EB5000</Id>
    <Name>ehs-bench simulation (fictitious vendor)</Name>
  </Vendor>
  <Descriptions>
    <Groups>
      <Group>
        <Type>EhsSimAnaIn</Type>
        <Name LcId="1033">ehs-bench simulated analog inputs</Name>
      </Group>
    </Groups>
    <Devices>
      <Device Physics="YY">
        <Type ProductCode="#x00000A14" RevisionNo="#x00010000">EHS-SIM-AI4</Type>
        <Name LcId="1033">EHS-SIM-AI4 4Ch analog input INT32 (LVDT, pA, pB, pS)</Name>
        <GroupType>EhsSimAnaIn</GroupType>
        <Fmmu>Inputs</Fmmu>
        <Sm ControlByte="#x20" DefaultSize="16" StartAddress="#x1100" Enable="1">Inputs</Sm>
        <TxPdo Fixed="1" Sm="0">
          <Index>#x1A00</Index>
          <Name>AI Ch1 LVDT position</Name>
          <Entry><Index>#x6000</Index><SubIndex>17</SubIndex><BitLen>32</BitLen><Name>Value</Name><DataType>DINT</DataType></Entry>
        </TxPdo>
        <TxPdo Fixed="1" Sm="0">
          <Index>#x1A01</Index>
          <Name>AI Ch2 pressure A</Name>
          <Entry><Index>#x6010</Index><SubIndex>17</SubIndex><BitLen>32</BitLen><Name>Value</Name><DataType>DINT</DataType></Entry>
        </TxPdo>
        <TxPdo Fixed="1" Sm="0">
          <Index>#x1A02</Index>
          <Name>AI Ch3 pressure B</Name>
          <Entry><Index>#x6020</Index><SubIndex>17</SubIndex><BitLen>32</BitLen><Name>Value</Name><DataType>DINT</DataType></Entry>
        </TxPdo>
        <TxPdo Fixed="1" Sm="0">
          <Index>#x1A03</Index>
          <Name>AI Ch4 supply pressure</Name>
          <Entry><Index>#x6030</Index><SubIndex>17</SubIndex><BitLen>32</BitLen><Name>Value</Name><DataType>DINT</DataType></Entry>
        </TxPdo>
        <Eeprom>
          <ByteSize>2048</ByteSize>
          <ConfigData>0500000000000000</ConfigData>
        </Eeprom>
      </Device>
    </Devices>
  </Descriptions>
</EtherCATInfo>
