<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS settings of the test run (set by the root conftest.py through FASTRTPS_DEFAULT_PROFILES_FILE). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
    <library_settings>
        <!-- Participants of one process exchange discovery and data through the transport with the full
             reliable protocol, as the nodes' processes do, not by direct intra-process calls: those count a
             sample as acknowledged when it is handed over, even when the receiving participant has not
             matched the sender yet and drops it - and then nothing ever repeats it. -->
        <intraprocess_delivery>OFF</intraprocess_delivery>
    </library_settings>
</dds>
