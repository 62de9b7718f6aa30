/* What Hasomed's ScienceMode 3 library (RehaMove3, V3.2.4) builds on the device's side (acks), and
   what its device-side extractors read from given request bytes. The builders are exported by
   libsmpt.a but not declared in its public headers: declared here as ScienceMode 4's sources declare
   them (argument use checked against the disassembly). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "smpt_client.h"
#include "smpt_ll_client.h"
uint32_t smpt_build_ack(uint8_t buffer[], uint32_t buffer_length, const Smpt_ack *const ack);
uint32_t smpt_build_ll_channel_config_ack(uint8_t buffer[], uint32_t buffer_length, const Smpt_ll_channel_config_ack *const a);
uint32_t smpt_build_ll_init_ack(uint8_t buffer[], uint32_t buffer_length, const Smpt_ll_init_ack *const a);
uint32_t smpt_build_get_device_id_ack(uint8_t buffer[], uint32_t buffer_length, const Smpt_get_device_id_ack *const a);
uint32_t smpt_build_get_stim_status_ack(uint8_t buffer[], uint32_t buffer_length, const Smpt_get_stim_status_ack *const a);
uint32_t smpt_build_get_version_ack(uint8_t buffer[], uint32_t buffer_length, const Smpt_get_version_ack *const a, Smpt_Cmd cmd);
bool smpt_extract_ll_init(Smpt_ll_init *const ll_init, const uint8_t packet[], uint32_t packet_length);
bool smpt_extract_ll_channel_config(Smpt_ll_channel_config *const c, const uint8_t packet[], uint32_t packet_length);

static void show(const char *what, const uint8_t *b, uint32_t n) {
    printf("%s:", what); for (uint32_t i = 0; i < n; i++) printf(" %02X", b[i]); printf("\n");
}
static uint32_t parse(uint8_t *out, int argc, char **argv) {
    uint32_t n = 0; for (int i = 2; i < argc; i++) out[n++] = (uint8_t) strtol(argv[i], NULL, 16); return n;
}
int main(int argc, char **argv) {
    static uint8_t buf[1200]; uint32_t n;
    if (argc > 2 && !strcmp(argv[1], "ll_init")) {
        n = parse(buf, argc, argv); Smpt_ll_init i; memset(&i, 0, sizeof i);
        int ok = smpt_extract_ll_init(&i, buf, n);
        printf("extract_ll_init: ok=%d number=%u hv=%d demux=%d denervation=%d\n", ok, i.packet_number, i.high_voltage_level, i.enable_demux, i.enable_denervation);
        return 0;
    }
    if (argc > 2 && !strcmp(argv[1], "ll_channel_config")) {
        n = parse(buf, argc, argv); Smpt_ll_channel_config c; memset(&c, 0, sizeof c);
        int ok = smpt_extract_ll_channel_config(&c, buf, n);
        printf("extract_ll_channel_config: ok=%d number=%u execute=%d channel=%d modify_demux=%d points=%u", ok, c.packet_number, c.enable_stimulation, c.channel, c.modify_demux, c.number_of_points);
        for (int k = 0; k < c.number_of_points && k < 16; k++) printf(" (%u us, %.1f mA, interp %u)", c.points[k].time, c.points[k].current, c.points[k].interpolation_mode);
        printf("\n"); return 0;
    }
    Smpt_ll_channel_config_ack cc = {4, Smpt_Result_Successful, Smpt_Channel_Red};
    n = smpt_build_ll_channel_config_ack(buf, sizeof buf, &cc); show("Ll_Channel_Config_Ack n4 ok", buf, n);
    cc.packet_number = 5;
    n = smpt_build_ll_channel_config_ack(buf, sizeof buf, &cc); show("Ll_Channel_Config_Ack n5 ok", buf, n);
    cc.result = Smpt_Result_Electrode_Error; cc.electrode_error = Smpt_Channel_Blue;
    n = smpt_build_ll_channel_config_ack(buf, sizeof buf, &cc); show("Ll_Channel_Config_Ack n5 electrode error on blue", buf, n);
    Smpt_ll_init_ack ia; memset(&ia, 0, sizeof ia); ia.packet_number = 3;
    n = smpt_build_ll_init_ack(buf, sizeof buf, &ia); show("Ll_Init_Ack n3 ok", buf, n);
    Smpt_ack a = {8, Smpt_Cmd_Ll_Stop_Ack, Smpt_Result_Successful};
    n = smpt_build_ack(buf, sizeof buf, &a); show("Ll_Stop_Ack n8 (generic ack)", buf, n);
    a.packet_number = 1; a.command_number = Smpt_Cmd_Unknown_Cmd; a.result = Smpt_Result_Successful;
    n = smpt_build_ack(buf, sizeof buf, &a); show("Unknown_Cmd n1 (generic ack)", buf, n);
    Smpt_get_device_id_ack d; memset(&d, 0, sizeof d); d.packet_number = 0; memcpy(d.device_id, "ABCDEFGHIJ", 10);
    n = smpt_build_get_device_id_ack(buf, sizeof buf, &d); show("Get_Device_Id_Ack n0", buf, n);
    Smpt_get_stim_status_ack s = {2, Smpt_Result_Successful, Smpt_Stim_Status_Ll_Initialized, Smpt_High_Voltage_Default};
    n = smpt_build_get_stim_status_ack(buf, sizeof buf, &s); show("Get_Stim_Status_Ack n2 ll_initialized", buf, n);
    Smpt_get_version_ack v; memset(&v, 0, sizeof v); v.packet_number = 1;
    v.uc_version.fw_version.major = 2; v.uc_version.fw_version.minor = 1; v.uc_version.fw_version.revision = 16;
    v.uc_version.smpt_version.major = 3; v.uc_version.smpt_version.minor = 2; v.uc_version.smpt_version.revision = 4;
    n = smpt_build_get_version_ack(buf, sizeof buf, &v, Smpt_Cmd_Get_Version_Main_Ack); show("Get_Version_Main_Ack n1 fw 2.1.16 sm 3.2.4", buf, n);
    return 0;
}
