/* The same requests and acks as sm3_capture.c/sm3_server.c, built by Hasomed's ScienceMode 4 library
   (sources, V4.0.0), for the side-by-side table. */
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
#include "smpt_ll_packet_server.h"
#include "smpt_packet_server.h"
#include "smpt_packet_general.h"
static int master;
static void dump(const char *what) {
    unsigned char buf[4096]; int n = 0; struct pollfd p = {master, POLLIN, 0};
    usleep(20000);
    while (poll(&p, 1, 50) > 0) { int k = read(master, buf + n, sizeof buf - n); if (k <= 0) break; n += k; }
    printf("%s:", what); for (int i = 0; i < n; i++) printf(" %02X", buf[i]); printf("\n");
}
static void show(const char *what, const uint8_t *b, uint32_t n) {
    printf("%s:", what); for (uint32_t i = 0; i < n; i++) printf(" %02X", b[i]); printf("\n");
}
int main(void) {
    master = posix_openpt(O_RDWR | O_NOCTTY); grantpt(master); unlockpt(master);
    struct termios raw; tcgetattr(master, &raw); cfmakeraw(&raw); tcsetattr(master, TCSANOW, &raw);
    char *slave = ptsname(master);
    static Smpt_device device; memset(&device, 0, sizeof device);
    if (!smpt_open_serial_port(&device, slave)) { printf("open failed\n"); return 1; }
    struct termios t; int fd = open(slave, O_RDWR | O_NOCTTY); tcgetattr(fd, &t);
    printf("termios: ospeed=%u B3000000=%u CSTOPB=%d CRTSCTS=%d PARENB=%d CS8=%d\n", (unsigned) cfgetospeed(&t),
           (unsigned) B3000000, !!(t.c_cflag & CSTOPB), !!(t.c_cflag & CRTSCTS), !!(t.c_cflag & PARENB), (t.c_cflag & CSIZE) == CS8);
    close(fd);
    smpt_send_get_device_id(&device, 0); dump("Get_Device_Id n0");
    smpt_send_get_extended_version(&device, 1); dump("Get_Extended_Version n1");
    smpt_send_get_stim_status(&device, 2); dump("Get_Stim_Status n2");
    Smpt_ll_init init; smpt_clear_ll_init(&init); init.packet_number = 3;
    smpt_send_ll_init(&device, &init); dump("Ll_Init hv=default n3");
    Smpt_ll_channel_config c; smpt_clear_ll_channel_config(&c);
    c.enable_stimulation = true; c.channel = Smpt_Channel_Blue; c.connector = 0; c.number_of_points = 3; c.packet_number = 5;
    c.points[0].time = 200; c.points[0].current = 20.5; c.points[1].time = 100; c.points[1].current = 0;
    c.points[2].time = 200; c.points[2].current = -20.5;
    smpt_send_ll_channel_config(&device, &c); dump("Ll_Channel_Config blue n5");
    smpt_send_ll_stop(&device, 8); dump("Ll_Stop n8");
    static uint8_t buf[1200]; uint32_t n;
    Smpt_ll_channel_config_ack cc; memset(&cc, 0, sizeof cc); cc.packet_number = 5; cc.channel = Smpt_Channel_Red;
    n = smpt_build_ll_channel_config_ack(buf, sizeof buf, &cc); show("Ll_Channel_Config_Ack n5 ok", buf, n);
    Smpt_ll_init_ack ia; memset(&ia, 0, sizeof ia); ia.packet_number = 3;
    n = smpt_build_ll_init_ack(buf, sizeof buf, &ia); show("Ll_Init_Ack n3 ok", buf, n);
    return 0;
}
