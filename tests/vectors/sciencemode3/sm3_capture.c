/* Capture the bytes Hasomed's ScienceMode 3 library (RehaMove3, V3.2.4) writes for each request,
   through a pty, and decode what its receiver makes of given acknowledgement bytes. */
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <fcntl.h>
#include <unistd.h>
#include <termios.h>
#include <poll.h>
#include "smpt_client.h"
#include "smpt_ll_client.h"

static int master;
static void dump(const char *what) {
    unsigned char buf[4096]; int n = 0; struct pollfd p = {master, POLLIN, 0};
    usleep(20000);
    while (poll(&p, 1, 50) > 0) { int k = read(master, buf + n, sizeof buf - n); if (k <= 0) break; n += k; }
    printf("%s:", what); for (int i = 0; i < n; i++) printf(" %02X", buf[i]); printf("\n");
}
static unsigned char hex(const char *s) { return (unsigned char) strtol(s, NULL, 16); }

int main(int argc, char **argv) {
    master = posix_openpt(O_RDWR | O_NOCTTY); grantpt(master); unlockpt(master);
    struct termios raw; tcgetattr(master, &raw); cfmakeraw(&raw); tcsetattr(master, TCSANOW, &raw);
    char *slave = ptsname(master);
    static Smpt_device device; memset(&device, 0, sizeof device);
    if (!smpt_open_serial_port(&device, slave)) { printf("open failed\n"); return 1; }
    struct termios t; int fd = open(slave, O_RDWR | O_NOCTTY); tcgetattr(fd, &t);
    printf("termios: ospeed=%u B3000000=%u cflag CSTOPB=%d CRTSCTS=%d PARENB=%d CS8=%d\n",
           (unsigned) cfgetospeed(&t), (unsigned) B3000000, !!(t.c_cflag & CSTOPB), !!(t.c_cflag & CRTSCTS),
           !!(t.c_cflag & PARENB), (t.c_cflag & CSIZE) == CS8);
    close(fd);
    if (argc > 1) {  /* decode acknowledgement bytes given as hex on the command line */
        unsigned char in[512]; int n = 0;
        for (int i = 1; i < argc; i++) in[n++] = hex(argv[i]);
        write(master, in, n); usleep(20000);
        int got = 0;
        for (int k = 0; k < 20 && !got; k++) { got = smpt_new_packet_received(&device); if (!got) usleep(5000); }
        if (!got) { printf("no packet received\n"); return 0; }
        Smpt_ack ack; smpt_last_ack(&device, &ack);
        printf("ack: number=%u command=%u result=%d\n", ack.packet_number, ack.command_number, ack.result);
        if (ack.command_number == Smpt_Cmd_Ll_Channel_Config_Ack) {
            Smpt_ll_channel_config_ack c; memset(&c, 0x55, sizeof c);
            int ok = smpt_get_ll_channel_config_ack(&device, &c);
            printf("ll_channel_config_ack: ok=%d number=%u result=%d electrode_error=%d\n", ok, c.packet_number, c.result, c.electrode_error);
        }
        if (ack.command_number == Smpt_Cmd_Get_Device_Id_Ack) {
            Smpt_get_device_id_ack d; memset(&d, 0, sizeof d);
            int ok = smpt_get_get_device_id_ack(&device, &d);
            printf("device_id_ack: ok=%d result=%d id=%.10s\n", ok, d.result, d.device_id);
        }
        if (ack.command_number == Smpt_Cmd_Get_Stim_Status_Ack) {
            Smpt_get_stim_status_ack s; memset(&s, 0, sizeof s);
            int ok = smpt_get_get_stim_status_ack(&device, &s);
            printf("stim_status_ack: ok=%d result=%d status=%d hv=%d\n", ok, s.result, s.stim_status, s.high_voltage_level);
        }
        if (ack.command_number == Smpt_Cmd_Ll_Init_Ack) {
            Smpt_ll_init_ack s; memset(&s, 0, sizeof s);
            int ok = smpt_get_ll_init_ack(&device, &s);
            printf("ll_init_ack: ok=%d result=%d\n", ok, s.result);
        }
        return 0;
    }
    smpt_send_get_device_id(&device, 0); dump("Get_Device_Id n0");
    smpt_send_get_version_main(&device, 1); dump("Get_Version_Main n1");
    smpt_send_get_stim_status(&device, 2); dump("Get_Stim_Status n2");
    Smpt_ll_init init; smpt_clear_ll_init(&init); init.packet_number = 3; init.high_voltage_level = Smpt_High_Voltage_Default;
    smpt_send_ll_init(&device, &init); dump("Ll_Init hv=default n3");
    init.packet_number = 4; init.high_voltage_level = Smpt_High_Voltage_150V;
    smpt_send_ll_init(&device, &init); dump("Ll_Init hv=150V n4");
    Smpt_ll_channel_config c; smpt_clear_ll_channel_config(&c);
    c.enable_stimulation = true; c.channel = Smpt_Channel_Blue; c.number_of_points = 3; c.packet_number = 5;
    c.points[0].time = 200; c.points[0].current = 20.5;
    c.points[1].time = 100; c.points[1].current = 0;
    c.points[2].time = 200; c.points[2].current = -20.5;
    smpt_send_ll_channel_config(&device, &c); dump("Ll_Channel_Config blue +20.5/100/-20.5 mA 200us n5");
    c.channel = Smpt_Channel_White; c.packet_number = 6;
    smpt_send_ll_channel_config(&device, &c); dump("Ll_Channel_Config white n6");
    c.enable_stimulation = false; c.number_of_points = 0; c.packet_number = 7;
    smpt_send_ll_channel_config(&device, &c); dump("Ll_Channel_Config white, no execute n7");
    smpt_send_ll_stop(&device, 8); dump("Ll_Stop n8");
    smpt_send_reset(&device, 9); dump("Reset n9");
    return 0;
}
